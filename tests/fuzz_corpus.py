"""Mutation fuzzing of the binary readers: a fixed-seed corpus of damaged files, read in a
worker process that has an address-space limit, one mutant after another.

Seeds are the small, valid recordings the reader tests write (ULog, ROS 1 bags plain and
compressed, a ROS 2 sqlite bag, MCAP, tlog, DataFlash, Crazyflie uSD). Mutant i of a campaign
is a pure function of (campaign seed, i): the same numbers always give the same bytes, so a
failure is reproduced with `python tests/fuzz_corpus.py --seed S --first I --mutants 1 -v`.

Each mutant must read into a valid Log or raise a FlowodomError whose message is one line
starting with the file's name. Anything else (another exception, including MemoryError under
the limit, a hang past the timeout, a crash of the worker) is a failure. docs/robustness.md.
"""

from __future__ import annotations

import argparse
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
MEMORY_LIMIT = 2 << 30  # bytes of address space for the worker; the readers need ~0.6 GiB
TIMEOUT_S = 30.0  # per mutant; a healthy read of these seeds takes well under a second


# ---- seeds -------------------------------------------------------------------------------------


def write_seeds(d: Path) -> dict[str, Path]:
    """The valid recordings every mutant starts from, by name."""
    sys.path.insert(0, str(HERE))
    from test_crazyflie import _records
    from test_io_mavlink import make_bin, make_tlog
    from test_io_rosbag import write_fixture
    from test_io_ulog import make_ulog
    from usd_fixture import write_usd

    d.mkdir(parents=True, exist_ok=True)
    return {
        "ulog": make_ulog(d / "seed.ulg"),
        "ros1": write_fixture(d / "seed.bag", "ros1", chunk=4096),
        "ros1-bz2": write_fixture(d / "seed-bz2.bag", "ros1", "bz2", chunk=4096),
        "ros1-lz4": write_fixture(d / "seed-lz4.bag", "ros1", "lz4", chunk=4096),
        "ros2": write_fixture(d / "seed2", "ros2"),
        "mcap": write_fixture(d / "seedm", "mcap"),
        "tlog": make_tlog(d / "seed.tlog"),
        "dataflash": make_bin(d / "seed.bin"),
        "crazyflie": write_usd(d / "seed-usd", _records(200_000)),
    }


# ---- mutations ---------------------------------------------------------------------------------

MAGIC_BYTES = {"ulog": 16, "ros1": 13, "mcap": 8, "dataflash": 3, "crazyflie": 5, "ros2": 16}
Mutation = Callable[[bytes, np.random.Generator, int], bytes]


def _span(n: int, rng: np.random.Generator) -> tuple[int, int]:
    """A random stretch [a, b) of a buffer of n bytes, mostly short."""
    a = int(rng.integers(0, n))
    length = int(min(n - a, rng.geometric(1 / 32)))
    return a, a + length


def flip(b: bytes, rng: np.random.Generator, magic: int) -> bytes:
    out = bytearray(b)
    for _ in range(int(rng.integers(1, 9))):
        i = int(rng.integers(magic, len(out)))
        out[i] ^= 1 << int(rng.integers(0, 8))
    return bytes(out)


def overwrite(b: bytes, rng: np.random.Generator, magic: int) -> bytes:
    """Random bytes or a boundary value (0, -1, INT_MAX, INT_MIN) of 1 to 8 bytes."""
    out = bytearray(b)
    width = int(rng.choice([1, 2, 4, 8]))
    i = int(rng.integers(magic, max(magic + 1, len(out) - width)))
    choice = int(rng.integers(0, 5))
    value = (
        rng.bytes(width)
        if choice == 0
        else [bytes(width), b"\xff" * width, b"\xff" * (width - 1) + b"\x7f"][choice % 3]
    )
    if choice == 4:
        value = bytes(width - 1) + b"\x80"
    out[i : i + width] = value
    return bytes(out[: len(b)])


def truncate(b: bytes, rng: np.random.Generator, magic: int) -> bytes:
    return b[: int(rng.integers(0, len(b)))]


def duplicate(b: bytes, rng: np.random.Generator, magic: int) -> bytes:
    a, e = _span(len(b) - magic, rng)
    at = int(rng.integers(magic, len(b) + 1))
    return b[:at] + b[magic + a : magic + e] + b[at:]


def zero(b: bytes, rng: np.random.Generator, magic: int) -> bytes:
    a, e = _span(len(b) - magic, rng)
    return b[: magic + a] + bytes(e - a) + b[magic + e :]


def delete(b: bytes, rng: np.random.Generator, magic: int) -> bytes:
    a, e = _span(len(b) - magic, rng)
    return b[: magic + a] + b[magic + e :]


def garbage(b: bytes, rng: np.random.Generator, magic: int) -> bytes:
    """The magic, then random bytes."""
    return b[:magic] + rng.bytes(int(rng.integers(0, 4096)))


MUTATIONS: dict[str, Mutation] = {
    "flip": flip,
    "overwrite": overwrite,
    "truncate": truncate,
    "duplicate": duplicate,
    "zero": zero,
    "delete": delete,
    "garbage": garbage,
}


@dataclass(frozen=True)
class Mutant:
    index: int
    seed_name: str
    mutation: str
    allow_truncated: bool


def mutant(seed: int, index: int, seed_names: list[str]) -> Mutant:
    """Which seed, which mutation: every pair is visited in turn."""
    name = seed_names[index % len(seed_names)]
    kind = list(MUTATIONS)[(index // len(seed_names)) % len(MUTATIONS)]
    return Mutant(index, name, kind, bool((index // (len(seed_names) * len(MUTATIONS))) % 2))


def _mutated_file(seed_path: Path) -> Path:
    """The file of a seed that mutations damage (a ROS 2 bag's database)."""
    if seed_path.is_dir():
        return next(seed_path.glob("*.db3"))
    return seed_path


def materialise(m: Mutant, seed: int, seeds: dict[str, Path], work: Path) -> Path:
    """Write mutant m into `work` and return the path to read (keeps the seed's name, which
    tlog sniffing and rosbags' storage choice go by)."""
    rng = np.random.default_rng([seed, m.index])
    src = seeds[m.seed_name]
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    dst = work / src.name
    if src.is_dir():
        shutil.copytree(src, dst)
        # One in four ROS 2 mutants damages the metadata instead of the database.
        target = dst / "metadata.yaml" if rng.random() < 0.25 else _mutated_file(dst)
    else:
        shutil.copy(src, dst)
        target = dst
    data = target.read_bytes()
    magic = MAGIC_BYTES.get(m.seed_name.split("-")[0], 0) if target.suffix != ".yaml" else 0
    magic = min(magic, max(0, len(data) - 1))
    target.write_bytes(MUTATIONS[m.mutation](data, rng, magic))
    return dst


# ---- reading one mutant ------------------------------------------------------------------------


def verdict(path: Path, allow_truncated: bool) -> tuple[str, str]:
    """('log', summary) or ('error', message) as the contract allows; ('FAIL', what) else."""
    import traceback

    from flowodom.errors import FlowodomError
    from flowodom.io import ReadOptions, read_log

    try:
        log = read_log(path, ReadOptions(allow_truncated=allow_truncated))
    except FlowodomError as e:
        msg = str(e)
        if "\n" in msg or not msg.startswith(str(path)):
            return "FAIL", f"message not one line naming the file: {msg[:300]!r}"
        return "error", msg
    except BaseException as e:  # the contract: nothing else may come out of a reader
        frame = traceback.extract_tb(e.__traceback__)[-1]
        where = f"{Path(frame.filename).name}:{frame.lineno}"
        return "FAIL", f"{type(e).__name__} at {where}: {str(e)[:200]!r}".replace("\n", " ")
    return "log", f"imu {len(log.imu.t)}, flow {len(log.flow.t)}"


def worker(seed: int, first: int, count: int, seeds_dir: Path, work: Path) -> None:
    """Print one tab-separated line per mutant: index, seed, mutation, status, detail."""
    import resource
    import signal

    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    signal.signal(signal.SIGALRM, signal.SIG_DFL)  # a C-level hang is caught by the parent
    seeds = _seeds(seeds_dir)
    names = sorted(seeds)
    for i in range(first, first + count):
        m = mutant(seed, i, names)
        path = materialise(m, seed, seeds, work)
        status, detail = verdict(path, m.allow_truncated)
        print(i, m.seed_name, m.mutation, status, detail.replace("\t", " "), sep="\t", flush=True)


def _seeds(d: Path) -> dict[str, Path]:
    """The seeds `prepare` saved: name -> the file or directory inside d/<name>/."""
    return {sub.name: next(sub.iterdir()) for sub in sorted(d.iterdir())}


def prepare(d: Path) -> Path:
    """Write the seeds under d/seeds/<name>/ and return that directory."""
    seeds = write_seeds(d / "written")
    root = d / "seeds"
    for name, p in seeds.items():
        (root / name).mkdir(parents=True)
        # An MCAP seed is a file inside the rosbag2 directory its writer made: keep the file.
        (shutil.copytree if p.is_dir() else shutil.copy)(p, root / name / p.name)
    return root


# ---- a campaign --------------------------------------------------------------------------------


@dataclass
class Result:
    index: int
    seed_name: str
    mutation: str
    status: str  # log, error, FAIL, HANG, CRASH
    detail: str


def campaign(seed: int, first: int, count: int, d: Path) -> Iterator[Result]:
    """Run mutants first .. first+count-1 in worker processes; a worker that hangs is killed
    and its mutant reported, and a fresh worker carries on with the next one."""
    seeds_dir = prepare(d)
    names = sorted(_seeds(seeds_dir))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), *sys.path])}
    nxt, stop = first, first + count
    while nxt < stop:
        cmd = [sys.executable, __file__, "--worker", "--seed", str(seed), "--dir", str(d)]
        cmd += ["--first", str(nxt), "--mutants", str(stop - nxt)]
        with (d / "worker.err").open("w+") as err:
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, env=env)
            lines: queue.Queue[str | None] = queue.Queue()
            threading.Thread(target=_pump, args=(proc, lines), daemon=True).start()
            while nxt < stop:
                try:
                    line = lines.get(timeout=TIMEOUT_S)
                except queue.Empty:
                    proc.kill()
                    status, detail = "HANG", f"no verdict in {TIMEOUT_S:g} s"
                else:
                    if line is not None:
                        i, name, kind, status, detail = line.rstrip("\n").split("\t", 4)
                        nxt = int(i) + 1
                        yield Result(int(i), name, kind, status, detail)
                        continue
                    err.seek(0)
                    tail = err.read().strip().splitlines() or [f"exit status {proc.wait()}"]
                    status, detail = "CRASH", tail[-1][:200]
                m = mutant(seed, nxt, names)
                yield Result(nxt, m.seed_name, m.mutation, status, detail)
                nxt += 1
                break
            proc.wait()


def _pump(proc: subprocess.Popen[str], lines: queue.Queue[str | None]) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.put(line)
    lines.put(None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--mutants", type=int, default=300)
    ap.add_argument("--dir", type=Path)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("-v", "--verbose", action="store_true", help="print every verdict")
    a = ap.parse_args()
    if a.worker:
        worker(a.seed, a.first, a.mutants, a.dir / "seeds", a.dir / "work")
        return
    with tempfile.TemporaryDirectory(prefix="flowodom-fuzz-") as tmp:
        counts: Counter[str] = Counter()
        for r in campaign(a.seed, a.first, a.mutants, a.dir or Path(tmp)):
            counts[r.status] += 1
            if a.verbose or r.status not in ("log", "error"):
                print(r.index, r.seed_name, r.mutation, r.status, r.detail, sep="\t")
        print(dict(counts))


if __name__ == "__main__":
    main()
