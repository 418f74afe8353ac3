"""Coverage-guided fuzzing of one binary reader with atheris (libFuzzer), beyond the fixed
mutation corpus of tests/fuzz_corpus.py. Optional: `pip install atheris`; docs/robustness.md.

    python tests/fuzz_atheris.py ulog -max_total_time=600 -rss_limit_mb=2048 -timeout=30

The first argument names a seed of fuzz_corpus.write_seeds (ulog, ros1, ros1-bz2, ros1-lz4,
mcap, tlog, dataflash, crazyflie); the rest go to libFuzzer. The seed starts the corpus (in
./fuzz-<name>/); libFuzzer keeps a crash, time-out or memory blow-up as crash-* files to
replay with `python tests/fuzz_atheris.py NAME crash-...`.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import atheris
import numpy  # noqa: F401  (imported first: only the readers are instrumented)
import scipy.spatial.transform  # noqa: F401

from fuzz_corpus import write_seeds

with atheris.instrument_imports(include=["flowodom", "rosbags", "pyulog", "pymavlink"]):
    # The readers import these when first called; here, so that they are instrumented too.
    import pymavlink.DFReader  # noqa: F401
    import pyulog  # noqa: F401
    import rosbags.highlevel  # noqa: F401
    from pymavlink.dialects.v20 import ardupilotmega  # noqa: F401

    from flowodom.errors import FlowodomError
    from flowodom.io import (  # noqa: F401
        ReadOptions,
        crazyflie,
        mavlink,
        read_log,
        recording,
        ros1_salvage,
        rosbag,
        ulog,
    )


def main() -> None:
    name, rest = sys.argv[1], sys.argv[2:]
    work = Path(tempfile.mkdtemp(prefix="flowodom-atheris-"))
    seed = write_seeds(work / "seeds")[name]
    if seed.is_dir():
        raise SystemExit(
            f"{name}: a directory seed (ROS 2); fuzz its .db3 with tests/fuzz_corpus.py"
        )
    corpus = Path(f"fuzz-{name}")
    corpus.mkdir(exist_ok=True)
    (corpus / "seed").write_bytes(seed.read_bytes())
    target = work / seed.name  # the seed's name: tlog sniffing goes by the extension

    def one(data: bytes) -> None:
        target.write_bytes(data)
        for allow in (False, True):
            try:
                read_log(target, ReadOptions(allow_truncated=allow))
            except FlowodomError as e:
                if "\n" in str(e) or not str(e).startswith(str(target)):
                    raise AssertionError(f"not one line naming the file: {e!s:.300}") from None

    files = [a for a in rest if not a.startswith("-")]
    atheris.Setup([sys.argv[0], *rest, *([] if files else [str(corpus)])], one)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
