"""`flowodom tune`: noise densities that make the predicted covariance honest, by maximum
likelihood over logs with a reference.

The estimate does not depend on the densities, and the covariance is linear in their squares
(eq. 6 adds q_i dt terms to a propagation that does not involve them). So one probe per log,
a run at the current values and one with each key doubled, gives the errors at K spaced-out
times and their joint covariance as an exact linear function of the variances q, reference
noise included. The joint covariance: the predicted P_k at each time on the diagonal, and
between times j < k the propagation of the error at j, Phi_kj P_j, where a heading error
psi_j turns the displacement from j to k (east error - psi (y_k - y_j), north + psi (x_k -
x_j)): dead-reckoning errors are random walks, so the errors at different times of one log
are strongly correlated, and only this joint likelihood counts what each log says once. The
client minimises log det Sigma(q) + e' Sigma(q)^-1 e summed over logs, over log q. Anything
not linear (the tilt covariance bound) is caught by probing again at the fitted values until
the fit stops moving. When the joint fit's mean NEES at the sampled times is far from its
expectation, the errors are no random walks of these noises (a scale error's position error
shrinks again when a flight turns back) and their increments would set densities that make
every error look small: the fit is then made per time (`Model.per_time`), which matches the
mean NEES, and a note says so.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..config import SCHEMA
from ..errors import ConfigError, FlowodomError
from ..log import ReferenceStream
from . import engine, inputs
from .engine import Fragment
from .inputs import LogSource

if TYPE_CHECKING:
    from distributed import Client

Array = NDArray[np.float64]
KEYS = ("noise.speed_density", "noise.gyro_density")
PROBE_FACTOR = 2.0  # each key's probe run uses its density times this
MAX_PROBES = 4
TOLERANCE = 0.01  # the fit has converged when no density moves by more than this fraction
# The joint fit stands when the mean NEES it predicts at the sampled times is within this
# factor of its expectation; else the errors are no random walks of the tuned noises.
RANDOM_WALK_FACTOR = 2.0


def check_keys(keys: Sequence[str]) -> list[tuple[str, str]]:
    """(section, key) of each dotted key: a number in the schema (a density or a sigma)."""
    out = []
    for k in keys:
        section, _, key = k.partition(".")
        spec = SCHEMA.get(section, ("", {}))[1].get(key)
        if spec is None or not isinstance(spec.default, float):
            raise ConfigError("--keys", f"{k!r} is not a numeric configuration key")
        out.append((section, key))
    return out


def _fragment(keys: Sequence[tuple[str, str]], values: Sequence[float]) -> Fragment:
    body: dict[str, dict[str, Any]] = {}
    for (s, k), v in zip(keys, values, strict=True):
        body.setdefault(s, {})[k] = float(v)
    return Fragment("tune", body)


@dataclass(frozen=True)
class Probe:
    source: LogSource
    keys: tuple[tuple[str, str], ...]
    values: tuple[float, ...] | None  # None: the log's own configuration (the first probe)
    samples: int  # spaced-out times per log


def joint_cov(p: Array, xy: Array, ref_var: Sequence[float], dof: int) -> Array:
    """The joint covariance (K dof, K dof) of the errors at K times, from the predicted (K, 3,
    3) covariances over (east, north, heading), the positions (K, 2) and the reference's
    variances per component (independent at different times): `dof` 2 leaves heading out."""
    k = len(p)
    big = np.empty((k, 3, k, 3))
    for j in range(k):
        # Phi_kj P_j: the heading row of P_j turned into position by the later displacement.
        d = xy - xy[j]
        block = np.broadcast_to(p[j], (k, 3, 3)).copy()
        block[:, 0, :] -= d[:, 1, None] * p[j][2]
        block[:, 1, :] += d[:, 0, None] * p[j][2]
        big[j:, :, j, :] = block[j:]
        big[j, :, j:, :] = np.transpose(block[j:], (2, 0, 1))
        big[j, :, j, :] += np.diag(ref_var)
    return np.ascontiguousarray(big[:, :dof, :, :dof].reshape(k * dof, k * dof))


def _predicted(
    loaded: inputs.Loaded,
    ref: ReferenceStream,
    cfg: engine.Config,
    traj: Any,
    rows: NDArray[np.intp],
    dof: int,
) -> Array:
    """`joint_cov` of a trajectory's errors at associated rows of `ref` (the log's reference
    without its glitches, as `evaluate` takes it), with the reference's noise as
    `evaluate.errors` adds it."""
    from ..evaluate.align import align
    from ..evaluate.associate import associate
    from ..evaluate.errors import RefNoise
    from ..trajectory import cov_block

    ev_cfg = loaded.evaluation_config(cfg)
    ev = ev_cfg["evaluate"]
    a, _, _ = align(associate(traj, ref, ev["max_gap_s"]), ev["align"])
    p = cov_block(a.est_cov_upper[rows], (0, 1, 5), a.cov_kept)
    noise = RefNoise.from_config(ev_cfg)
    return joint_cov(p, a.ref_pos[rows, :2], (noise.xy**2, noise.xy**2, noise.yaw**2), dof)


def probe(task: Probe) -> dict[str, Any]:
    """On a worker: the log's errors at spaced-out times, S_k at the probe's values and A_i,k
    per key, and its NEES summary at those values. Failures become {'error': ...}."""
    try:
        return _probe(task)
    except Exception as e:  # a log that cannot be read or run is reported, the rest go on
        return {"name": task.source.name, "error": engine.error_line(e)}


def _probe(task: Probe) -> dict[str, Any]:
    from ..evaluate import evaluate
    from ..evaluate.glitches import without

    with engine.fetched(task.source.url) as path:
        loaded = inputs.load(task.source, path)
    if loaded.reference is None:
        raise FlowodomError(f"{task.source.url}: no reference to tune against")
    cfg = loaded.cfg
    values = task.values or tuple(float(cfg[s][k]) for s, k in task.keys)
    if not all(v > 0.0 for v in values):
        raise ConfigError(task.source.url, "every tuned key needs a value > 0 to start from")
    cfg = engine.derive(cfg, _fragment(task.keys, values))
    base = engine.run(loaded.log, cfg).trajectory
    ev = evaluate(base, loaded.reference, loaded.evaluation_config(cfg))
    ref = without(loaded.reference, ev.glitches)
    es = ev.errors
    times = np.linspace(es.t[0], es.t[-1], task.samples + 1)[1:]
    rows = np.unique(np.clip(np.searchsorted(es.t, times), 0, len(es.t) - 1))
    comps = ["east", "north", "heading"][: es.nees_dof]
    e = np.column_stack([es.error[c][rows] for c in comps])
    s0 = _predicted(loaded, ref, cfg, base, rows, len(comps))
    a = []
    for i, (section, key) in enumerate(task.keys):
        up = list(values)
        up[i] *= PROBE_FACTOR
        frag = _fragment([(section, key)], [up[i]])
        traj = engine.run(loaded.log, engine.derive(cfg, frag)).trajectory
        dq = up[i] ** 2 - values[i] ** 2
        a.append((_predicted(loaded, ref, cfg, traj, rows, len(comps)) - s0) / dq)
    nees = ev.result.errors.nees
    return {
        "name": task.source.name,
        "values": list(values),
        "e": e.tolist(),
        "S": s0.tolist(),
        "A": [x.tolist() for x in a],
        "nees": {
            "mean": nees.mean,
            "mean_bounds": nees.mean_bounds,
            "mean_within_bounds": nees.mean_within_bounds,
            "dof": nees.dof,
        },
        "components": comps,
    }


def _reduce(e: Array, s: Array, a: Array) -> tuple[Array, Array, Array]:
    """e (K d), Sigma and A in the span of Sigma's informative directions. While the attitude
    is held (parked), heading errors at different times are identical: Sigma is singular in
    their difference, and the same direction of every A is zero up to rounding. Those
    directions say nothing about q; they are found on Sigma scaled to unit diagonal (position
    and heading variances differ by orders of magnitude) and left out."""
    scale = 1.0 / np.sqrt(np.maximum(np.diagonal(s), 1e-300))
    corr = s * scale[:, None] * scale[None, :]
    lam, vec = np.linalg.eigh(corr)
    keep = vec[:, lam > 1e-8 * lam[-1]] * scale[:, None]
    return keep.T @ e.ravel(), keep.T @ s @ keep, np.einsum("ja,ijk,kb->iab", keep, a, keep)


@dataclass(frozen=True)
class Model:
    """The linear covariance model of probed logs: per log its variances q0 at the probe, its
    errors (K, d), their joint covariance Sigma at q0 (K d, K d) and d Sigma / d q_i (n, K d,
    K d); and the same in Sigma's informative directions (`_reduce`) for the likelihood."""

    q0: list[Array]
    e: list[Array]
    s: list[Array]
    a: list[Array]
    reduced: list[tuple[Array, Array, Array]]

    @classmethod
    def of(cls, probes: Sequence[dict[str, Any]]) -> Model:
        e = [np.asarray(p["e"]) for p in probes]
        s = [np.asarray(p["S"]) for p in probes]
        a = [np.asarray(p["A"]) for p in probes]
        q0 = [np.array(p["values"]) ** 2 for p in probes]
        return cls(q0, e, s, a, [_reduce(*x) for x in zip(e, s, a, strict=True)])

    def per_time(self) -> Model:
        """The same logs with their errors at different times taken as independent: Sigma
        and each A keep only their per-time blocks. Its fit makes the mean NEES at the sampled
        times match its expectation when the joint model cannot (errors that shrink again, as
        a scale error's does when a flight returns, are no random walk)."""
        masks = [np.kron(np.eye(len(e)), np.ones((e.shape[1],) * 2)) for e in self.e]
        s = [x * m for x, m in zip(self.s, masks, strict=True)]
        a = [x * m for x, m in zip(self.a, masks, strict=True)]
        return Model(self.q0, self.e, s, a, [_reduce(*x) for x in zip(self.e, s, a, strict=True)])

    @property
    def dof(self) -> float:
        """The expected NEES of one sampled time (its components, averaged over the logs)."""
        return sum(e.size for e in self.e) / max(sum(len(e) for e in self.e), 1)

    def covariances(self, q: Array) -> list[Array]:
        """Each log's Sigma(q)."""
        return [
            s0 + np.einsum("i,ijk->jk", q - q0, a)
            for q0, s0, a in zip(self.q0, self.s, self.a, strict=True)
        ]

    def terms(self, q: Array) -> tuple[float, Array]:
        """Negative log-likelihood (up to a constant) and its gradient in q."""
        nll, grad = 0.0, np.zeros(len(q))
        for q0, (x, s0, a) in zip(self.q0, self.reduced, strict=True):
            s = s0 + np.einsum("i,ijk->jk", q - q0, a)
            try:
                c = np.linalg.cholesky(s)
            except np.linalg.LinAlgError:
                return math.inf, grad
            inv = np.linalg.inv(s)
            w = inv @ x
            nll += 2.0 * float(np.sum(np.log(np.diagonal(c)))) + float(x @ w)
            # d/dq_i: tr(Sigma^-1 A_i) - w' A_i w
            grad += np.einsum("kj,ijk->i", inv, a) - np.einsum("j,ijk,k->i", w, a, w)
        return nll, grad

    def marginal(self, q: Array) -> list[Array]:
        """Each log's per-time covariances (K, d, d): the diagonal blocks of Sigma(q)."""
        out = []
        for e, s in zip(self.e, self.covariances(q), strict=True):
            k, d = e.shape
            blocks = s.reshape(k, d, k, d)
            out.append(blocks[np.arange(k), :, np.arange(k), :])
        return out

    def fit(self) -> Array:
        """The maximum-likelihood q (variances), searched over log q from q0."""
        from scipy.optimize import minimize

        def f(theta: Array) -> tuple[float, Array]:
            q = np.exp(theta)
            nll, g = self.terms(q)
            return (nll, g * q) if math.isfinite(nll) else (1e300, np.zeros(len(q)))

        start = np.exp(np.mean(np.log(self.q0), axis=0))
        res = minimize(f, np.log(start), jac=True, method="L-BFGS-B")
        return np.asarray(np.exp(res.x), dtype=np.float64)

    def mean_nees(self, q: Array) -> float:
        """The mean NEES at the sampled times that the model predicts at q."""
        total, n = 0.0, 0
        for e, s in zip(self.e, self.marginal(q), strict=True):
            total += float(np.einsum("mj,mj->", e, np.linalg.solve(s, e[:, :, None])[:, :, 0]))
            n += len(e)
        return total / max(n, 1)


@dataclass(frozen=True)
class TuneResult:
    keys: list[str]
    values: list[float]  # the fitted densities, in the keys' units
    before: list[dict[str, Any]]  # per log: name, NEES summary at the starting values
    after: list[dict[str, Any]]  # per log: the same at the fitted values, and why not inside
    probes: int  # rounds of probing until the fit stopped moving
    failed: list[dict[str, Any]]


# Per error component, what sets its predicted variance besides the noise densities.
UNTUNED = {
    "east": "the velocity scale's uncertainty, speed.uncalibrated_sigma; initial.sigma_xyz_m",
    "north": "the velocity scale's uncertainty, speed.uncalibrated_sigma; initial.sigma_xyz_m",
    "heading": "initial.sigma_yaw_deg; noise.gyro_offset_sigma, the gyro's unaveraged offset",
}


def _explain(p: dict[str, Any], keys: Sequence[str]) -> str:
    """Why a log's mean NEES stays outside its bounds at the fleet's densities: the component
    furthest from its predicted variance, how much of that variance the tuned keys do not set,
    and whether the log's own best densities would do better."""
    model = Model.of([p])
    q = np.array(p["values"]) ** 2
    e = model.e[0]
    var = np.diagonal(model.marginal(q)[0], axis1=1, axis2=2)
    rest = np.diagonal(model.marginal(np.zeros(len(q)))[0], axis1=1, axis2=2)
    ratio = np.mean(e * e / var, axis=0)
    c = int(np.argmax(np.abs(np.log(ratio))))
    comp = p["components"][c]
    text = f"its {comp} errors are {ratio[c]:.2g}x their predicted variance"
    share = float(np.mean(rest[:, c] / var[:, c]))
    if share > 0.5:
        text += f", {share:.0%} of which no tuned key sets (but {UNTUNED[comp]})"
    own = model.fit()
    own_nees = model.mean_nees(own)
    dens = ", ".join(f"{k} {math.sqrt(v):.3g}" for k, v in zip(keys, own, strict=True))
    dof = p["nees"]["dof"]
    if not dof / 1.5 <= own_nees <= 1.5 * dof:
        # The words follow the side the NEES is on: below, a term is too large; above, the
        # errors hold what no noise of these keys makes.
        why = (
            "its errors are smaller than what no tuned key sets predicts (the covariance is "
            "pessimistic there)"
            if own_nees < dof
            else "its errors do not grow like a random walk of these noises (a bias, a scale "
            "error, a reference problem)"
        )
        return (
            f"{text}; even its own best values ({dens}) leave a NEES of {own_nees:.2g} at the "
            f"sampled times: {why}"
        )
    return f"{text}; alone it would need {dens}: the logs disagree"


def _probe_all(
    client: Client, work: Sequence[Probe], progress: bool, desc: str
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Every log's probe on the cluster: those that worked and those that failed, in order."""
    from . import cluster

    got: dict[str, dict[str, Any]] = {}

    def done(t: Probe, r: dict[str, Any] | BaseException) -> bool:
        if isinstance(r, BaseException):
            r = {"name": t.source.name, "error": f"worker lost: {engine.error_line(r)}"}
        got[t.source.name] = r
        return "error" in r

    cluster.execute(client, work, probe, done, len(work), progress, desc)
    results = [got[w.source.name] for w in work]
    return [r for r in results if "error" not in r], [r for r in results if "error" in r]


def tune(
    srcs: Sequence[LogSource],
    keys: Sequence[str],
    client: Client,
    samples: int = 20,
    progress: bool = True,
    on_note: Callable[[str], None] | None = None,
) -> TuneResult:
    """Fit `keys` (densities or sigmas whose squares enter the covariance) to the logs."""
    note = on_note or (lambda _m: None)
    parsed = tuple(check_keys(keys))
    if samples < 2:
        raise ConfigError(f"--samples {samples}", "must be at least 2")
    values: tuple[float, ...] | None = None  # None: each log's own configuration
    before: list[dict[str, Any]] = []
    converged = False
    for round_ in range(1, MAX_PROBES + 1):
        work = [Probe(s, parsed, values, samples) for s in srcs]
        ok, failed = _probe_all(client, work, progress, f"tune round {round_}")
        if not ok:
            raise FlowodomError(f"tune: no log could be probed ({failed[0]['error']})")
        if round_ == 1:
            before = [{"name": p["name"], **p["nees"]} for p in ok]
        model = Model.of(ok)
        q = model.fit()
        predicted = model.mean_nees(q)
        per_time = not model.dof / RANDOM_WALK_FACTOR <= predicted <= RANDOM_WALK_FACTOR * model.dof
        if per_time:
            q = model.per_time().fit()
        new = np.sqrt(q)
        note(f"round {round_}: fit {', '.join(f'{v:.4g}' for v in new)}")
        if values is not None and np.max(np.abs(new / np.array(values) - 1.0)) <= TOLERANCE:
            converged = True
            break
        if round_ == MAX_PROBES:
            break  # the last probe's values stand: its NEES are the ones reported
        values = tuple(float(v) for v in new)
    if not converged:
        note(f"the fit still moved after {MAX_PROBES} rounds: densities of the last probe")
    if per_time:
        note(
            f"the joint likelihood's densities left a mean NEES of {predicted:.2g} at the "
            f"sampled times (expected {model.dof:.3g}): these errors do not grow like random "
            "walks of the tuned noises, so the densities are fitted to the errors at each "
            "time instead"
        )
    values = tuple(float(v) for v in ok[0]["values"])
    after = []
    for p in ok:
        row = {"name": p["name"], **p["nees"]}
        if not row.get("mean_within_bounds"):
            row["why"] = _explain(p, keys)
        after.append(row)
    return TuneResult(list(keys), list(values), before, after, round_, failed)


def write_config(result: TuneResult, path: str | Path) -> Path:
    """The fitted keys as a TOML file to pass with --config, written atomically."""
    import tomli_w

    from ..atomic import write_atomic_text

    body: dict[str, dict[str, float]] = {}
    for k, v in zip(result.keys, result.values, strict=True):
        section, _, key = k.partition(".")
        body.setdefault(section, {})[key] = v
    names = ", ".join(r["name"] for r in result.after)
    head = f"# flowodom tune: maximum-likelihood densities from {names}\n"
    text = head + tomli_w.dumps(body)
    write_atomic_text(path, lambda f: print(text, file=f, end=""))
    return Path(path)
