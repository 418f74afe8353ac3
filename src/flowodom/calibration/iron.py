"""The magnetometer's hard and soft iron, fitted from a log's own samples.

A magnetometer on a vehicle measures m = A b + h: the field b in the body frame, distorted by
the iron that moves with the vehicle (soft iron A, a 3x3 matrix near the identity) and offset by
its magnetised parts and the sensor's own bias (hard iron h, microtesla). The correction is
b = W (m - h) with W = A^-1, taken symmetric (a rotation left in A is indistinguishable from the
sensor's mounting).

Two fits, chosen by how much of the sphere of directions the samples cover:

- `ellipsoid`: the samples lie on the ellipsoid (m - h)' W'W (m - h) = F^2; an algebraic fit
  of the general quadric (least squares with the quadric's scale fixed), W its square root
  scaled to the field's strength F (the model's, else the samples' own mean).
- `level`: a vehicle that stays near level (a ground robot, a flyer that only yaws) turns the
  field about one axis only, so the samples trace an ellipse and the ellipsoid is not
  determined along the vertical. Then W acts on the horizontal pair only and the vertical hard
  iron comes from the field's known inclination: with the tilt of each sample (roll and pitch,
  when the log has them) the levelled field must have the model's vertical component and
  horizontal magnitude (a nonlinear least squares from the ellipse's start). Samples that
  turn through less than a full circle (`FULL_TURN_DEG`) do not show the ellipse's shape:
  `level-hard` fits the hard iron alone. Level samples cannot tell a vertical field leaking
  into x and y through soft iron from hard iron: the fit takes it as hard iron, which corrects
  the heading all the same.

Samples off the fitted surface (a motor's current, steel) are left out and the fit repeated.

Each fit carries its residual (the corrected field's magnitude against F, microtesla) and a
verdict, a sentence saying why the fit should not be trusted, or None.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..robust import robust_sigma

Array = NDArray[np.float64]

# The smallest spread of the samples (standard deviation along their flattest direction, over
# that along their widest) with which the ellipsoid's vertical terms are determined: a level
# vehicle's ~0.05, one tilted through +-30 deg ~0.3, a sensor turned over by hand ~0.8.
MIN_SPREAD_3D = 0.25
# With the tilts known: the ellipsoid when a tenth of the samples are tilted this far.
MIN_TILT_3D_DEG = 35.0
MIN_SAMPLES = 50
# The verdict's limits: a corrected field whose magnitude scatters more than this fraction of
# F, a soft iron stretching any axis outside this range, or a hard iron larger than this many
# times F points at disturbed samples (motors, steel) or an unmodelled sensor.
MAX_RESIDUAL = 0.05
SOFT_RANGE = (0.6, 1.6)
MAX_HARD = 5.0
# The samples must turn the field through at least MIN_TURN_DEG of heading to place the hard
# iron (twice that without the model's strength), FULL_TURN_DEG to see the ellipse of the soft
# iron too.
MIN_TURN_DEG = 90.0
FULL_TURN_DEG = 300.0
# Samples farther off the fitted surface than this many robust standard deviations are left
# out of the next of at most REFITS refits.
OUTLIER = 4.0
REFITS = 2
METHODS = ("ellipsoid", "level", "level-hard")


@dataclass(frozen=True)
class IronFit:
    """A magnetometer's iron: b = soft_iron (m - hard_iron_uT), all in the body frame (m the raw
    sample turned by `[mag] mount_rpy_deg`).

    `method` (`METHODS`: "ellipsoid", "level", or "level-hard" for the hard iron alone of
    samples that turned through less than a full circle), `field_uT` the strength it was
    scaled to, `residual_uT` the corrected samples' magnitude scatter about it (RMS),
    `spread` the samples' coverage (see `MIN_SPREAD_3D`), `n` the samples used of `n_total`
    (the others were off the fitted surface: disturbed), `verdict` why not to trust it
    (None: fine)."""

    hard_iron_uT: Array
    soft_iron: Array
    method: str
    field_uT: float
    residual_uT: float
    spread: float
    n: int
    n_total: int
    verdict: str | None = None

    def correct(self, m_uT: Array) -> Array:
        """(N, 3) raw samples -> the field in the body frame (uT)."""
        return (np.asarray(m_uT, dtype=np.float64) - self.hard_iron_uT) @ self.soft_iron.T

    def text(self) -> str:
        """One line for a person."""
        h = ", ".join(f"{x:+.2f}" for x in self.hard_iron_uT)
        w = np.linalg.eigvalsh(0.5 * (self.soft_iron + self.soft_iron.T))
        left = f" ({self.n_total - self.n} off it left out)" if self.n_total > self.n else ""
        return (
            f"{self.method} fit of {self.n} samples{left}: hard iron [{h}] uT, soft iron axes "
            f"{w.min():.3f}..{w.max():.3f}, residual {self.residual_uT:.2f} uT "
            f"({100 * self.residual_uT / self.field_uT:.1f} % of {self.field_uT:.1f} uT)"
        )


def spread(m_uT: Array) -> float:
    """How much of the sphere the samples cover: the standard deviation along their
    flattest principal direction over that along their widest (0: a circle, 1: a sphere)."""
    lam = np.linalg.eigvalsh(np.cov(np.asarray(m_uT, dtype=np.float64).T))
    return float(math.sqrt(max(lam[0], 0.0) / lam[-1])) if lam[-1] > 0 else 0.0


def _turned_over(m: Array, tilt: Array | None) -> bool:
    """Whether the samples see enough of the sphere for the ellipsoid: by the tilts when
    they are known (a disturbance does not make a level vehicle turn over), else by the
    samples' own spread."""
    if tilt is None:
        return spread(m) >= MIN_SPREAD_3D
    # The angle of the body's z axis from the vertical: tilt's (2, 2) element is its cosine.
    angle = np.degrees(np.arccos(np.clip(tilt[:, 2, 2], -1.0, 1.0)))
    return bool(np.percentile(angle, 90) >= MIN_TILT_3D_DEG)


def fit_iron(
    m_uT: Array,
    field_uT: float = math.nan,
    inclination_rad: float = math.nan,
    tilt: Array | None = None,
    method: str = "auto",
    where: str = "magnetometer",
) -> IronFit:
    """Fit the iron of (N, 3) raw samples (uT, body frame).

    `field_uT`, `inclination_rad`: the site's field (`geomag`; NaN: unknown, then the
    ellipsoid is scaled to the samples' own mean magnitude and the level fit cannot place the
    vertical hard iron). `tilt`: (N, 3, 3) body-to-level rotations (roll and pitch only) of
    each sample, None for a vehicle taken as level. `method`: "ellipsoid", "level" or "auto"
    (the ellipsoid when a tenth of the samples are tilted by `MIN_TILT_3D_DEG`, or without
    tilts when their `spread` reaches `MIN_SPREAD_3D`). InputError naming
    `where` when the samples cannot give a fit."""
    m = np.asarray(m_uT, dtype=np.float64)
    ok = np.isfinite(m).all(axis=1)
    if tilt is not None:
        ok &= np.isfinite(tilt).all(axis=(1, 2))
    m = m[ok]
    tilt = tilt[ok] if tilt is not None else None
    if len(m) < MIN_SAMPLES:
        raise InputError(where, f"{len(m)} samples; an iron fit needs at least {MIN_SAMPLES}")
    cover = spread(m)
    if method == "auto":
        method = "ellipsoid" if _turned_over(m, tilt) else "level"
    if method not in ("ellipsoid", "level"):  # level-hard is what level gives on an arc
        raise ValueError(f"unknown iron fit method {method!r}")
    keep = np.ones(len(m), dtype=bool)
    for _ in range(1 + REFITS):
        t = tilt[keep] if tilt is not None else None
        if method == "ellipsoid":
            hard, soft, strength = _ellipsoid(m[keep], field_uT, where)
            used = method
        else:
            hard, soft, strength, used = _level(m[keep], field_uT, inclination_rad, t, where)
        off = np.linalg.norm((m - hard) @ soft.T, axis=1) - strength
        # Disturbed samples (a motor's current, steel nearby) sit off the ellipsoid: refit
        # without those beyond OUTLIER robust standard deviations of the rest.
        scale = robust_sigma(off[keep], centre=0.0)
        inside = np.abs(off) <= OUTLIER * max(scale, 1e-3 * strength)
        if inside.sum() < MIN_SAMPLES or (inside == keep).all():
            break
        keep = inside
    residual = float(np.sqrt(np.mean(off[keep] ** 2)))
    fit = IronFit(hard, soft, used, strength, residual, cover, int(keep.sum()), len(m))
    return _judged(fit, field_uT)


def _ellipsoid(m: Array, field_uT: float, where: str) -> tuple[Array, Array, float]:
    """The general quadric x'Qx + 2 x'q + c = 0 through the samples (scaled about their mean
    so the normal equations stay well conditioned), its centre and square root."""
    mu = m.mean(axis=0)
    s = float(np.abs(m - mu).max()) or 1.0
    x, y, z = ((m - mu) / s).T
    # Q = [[a, d, e], [d, b, f], [e, f, c]]; the constraint a + b + c = 3 fixes the scale
    # (a sphere's trace), so the fit is a least squares in the other eight.
    design = np.column_stack(
        [x * x - z * z, y * y - z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z]
    )
    rhs = -3.0 * z * z
    coef, *_ = np.linalg.lstsq(np.column_stack([design, np.ones_like(x)]), rhs, rcond=None)
    a, b, d, e, f, p, q, r, k = coef
    c = 3.0 - a - b
    quad = np.array([[a, d, e], [d, b, f], [e, f, c]])
    not_one = "the samples do not lie on an ellipsoid"
    centre, root = _centre_and_root(
        quad, np.array([p, q, r]), k, where, not_one, f"{not_one} (a hyperboloid fits)"
    )
    hard = mu + s * centre
    # In raw units W maps the ellipsoid onto the unit sphere, scaled by F.
    unit = root / s
    strength = field_uT if math.isfinite(field_uT) else _own_strength(m, hard, unit)
    return hard, unit * strength, strength


def _own_strength(m: Array, hard: Array, unit: Array) -> float:
    """Without a model: the soft iron keeps the samples' mean magnitude about the centre."""
    raw = float(np.mean(np.linalg.norm(m - hard, axis=1)))
    cal = float(np.mean(np.linalg.norm((m - hard) @ unit.T, axis=1)))
    return raw / cal


def _level(
    m: Array, field_uT: float, incl: float, tilt: Array | None, where: str
) -> tuple[Array, Array, float, str]:
    """The horizontal ellipse (an algebraic conic fit; a circle, the hard iron alone, when the
    samples turn through less than `FULL_TURN_DEG`), then, with the field's inclination, the
    vertical hard iron and the refinement against the tilts. Returns hard, soft, strength and
    the method ("level" or "level-hard")."""
    if tilt is None:
        tilt = np.broadcast_to(np.eye(3), (len(m), 3, 3))
    level = np.einsum("nij,nj->ni", tilt, m)
    turned = _heading_turn(level[:, :2])
    known = math.isfinite(field_uT) and math.isfinite(incl)
    # The model's horizontal strength is the circle's radius: an arc then places its centre.
    least = MIN_TURN_DEG if known else 2 * MIN_TURN_DEG
    if turned < least:
        raise InputError(
            where,
            f"the samples turn through {turned:.0f} deg of heading; an iron fit needs a turn of "
            f"at least {least:.0f} deg (a full circle is best)"
            + ("" if known else " without the site's field ([site] latitude_deg, ..., date)"),
        )
    soft_seen = turned >= FULL_TURN_DEG
    method = "level" if soft_seen else "level-hard"
    centre, w2 = _ellipse(level[:, :2], where) if soft_seen else _circle(level[:, :2])
    if not known:
        h_strength = float(np.mean(np.linalg.norm((level[:, :2] - centre) @ w2.T, axis=1)))
        soft = np.eye(3)
        soft[:2, :2] = w2 * h_strength
        return np.array([centre[0], centre[1], 0.0]), soft, h_strength, method
    horizontal, up = field_uT * math.cos(incl), -field_uT * math.sin(incl)
    vertical_offset = float(np.mean(level[:, 2])) - up
    start = [centre[0], centre[1], vertical_offset]
    if soft_seen:
        start += _sym_params(w2 * horizontal)
    from scipy.optimize import least_squares

    def residuals(p: Array) -> Array:
        hard, soft = _unpack(p)
        b = np.einsum("nij,nj->ni", tilt, (m - hard) @ soft.T)
        return np.concatenate([np.hypot(b[:, 0], b[:, 1]) - horizontal, b[:, 2] - up])

    sol = least_squares(residuals, np.array(start), loss="soft_l1", f_scale=0.02 * field_uT)
    hard, soft = _unpack(sol.x)
    return hard, soft, field_uT, method


def _circle(xy: Array) -> tuple[Array, Array]:
    """The circle through 2-D points (|x|^2 = 2 x'c + k, linear): its centre and 1/radius
    (as the W of `_ellipse`)."""
    design = np.column_stack([2 * xy, np.ones(len(xy))])
    (cx, cy, k), *_ = np.linalg.lstsq(design, (xy * xy).sum(axis=1), rcond=None)
    radius = math.sqrt(max(k + cx * cx + cy * cy, 1e-12))
    return np.array([cx, cy]), np.eye(2) / radius


def _sym_params(w2: Array) -> list[float]:
    return [float(w2[0, 0]), float(w2[1, 1]), float(w2[0, 1])]


def _unpack(p: Array) -> tuple[Array, Array]:
    """Parameters: the hard iron, then (when fitted) the horizontal soft iron's three."""
    soft = np.eye(3)
    if len(p) > 3:
        soft[0, 0], soft[1, 1] = p[3], p[4]
        soft[0, 1] = soft[1, 0] = p[5]
    return np.asarray(p[:3], dtype=np.float64), soft


def _ellipse(xy: Array, where: str) -> tuple[Array, Array]:
    """The conic x'Qx + 2 x'q + c = 0 through 2-D points (trace of Q fixed at 2): its centre
    and the symmetric W with |W (x - centre)| = 1 on it."""
    mu = xy.mean(axis=0)
    s = float(np.abs(xy - mu).max()) or 1.0
    x, y = ((xy - mu) / s).T
    design = np.column_stack([x * x - y * y, 2 * x * y, 2 * x, 2 * y, np.ones_like(x)])
    coef, *_ = np.linalg.lstsq(design, -2.0 * y * y, rcond=None)
    a, d, p, q, k = coef
    quad = np.array([[a, d], [d, 2.0 - a]])
    not_one = "the horizontal samples do not lie on an ellipse"
    centre, root = _centre_and_root(quad, np.array([p, q]), k, where, not_one, not_one)
    return mu + s * centre, root / s


def _centre_and_root(
    quad: Array, lin: Array, k: float, where: str, singular: str, not_closed: str
) -> tuple[Array, Array]:
    """The centre of the conic or quadric x'Qx + 2 x'q + k = 0 and the symmetric W with
    |W (x - centre)| = 1 on it (Q / radius^2 = W'W); `singular` and `not_closed` say why
    there is none (InputError at `where`)."""
    try:
        centre = np.asarray(-np.linalg.solve(quad, lin), dtype=np.float64)
    except np.linalg.LinAlgError:
        raise InputError(where, singular) from None
    radius2 = float(centre @ quad @ centre - k)
    lam, vec = np.linalg.eigh(quad)
    if lam.min() <= 0 or radius2 <= 0:
        raise InputError(where, not_closed)
    return centre, vec @ np.diag(np.sqrt(lam / radius2)) @ vec.T


def _heading_turn(xy: Array) -> float:
    """The span of heading (deg) the horizontal samples cover about the centre of the circle
    through them: 360 for a full circle, less for an arc."""
    centre, _ = _circle(xy)
    d = xy - centre
    angles = np.sort(np.arctan2(d[:, 1], d[:, 0]))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * np.pi]))
    return float(np.degrees(2 * np.pi - gaps.max()))


def _judged(fit: IronFit, field_uT: float) -> IronFit:
    """The fit with its verdict: the reasons it should not be trusted, or None."""
    why = []
    if fit.residual_uT > MAX_RESIDUAL * fit.field_uT:
        why.append(
            f"the corrected field's magnitude scatters {fit.residual_uT:.2f} uT "
            f"({100 * fit.residual_uT / fit.field_uT:.0f} % of {fit.field_uT:.1f} uT): "
            "disturbed samples (motors, steel) or a sensor that is not linear"
        )
    axes = np.linalg.eigvalsh(0.5 * (fit.soft_iron + fit.soft_iron.T))
    if axes.min() < SOFT_RANGE[0] or axes.max() > SOFT_RANGE[1]:
        why.append(
            f"the soft iron stretches an axis by {axes.min():.2f}..{axes.max():.2f} (plausible "
            f"{SOFT_RANGE[0]}..{SOFT_RANGE[1]}): check the units and the samples"
        )
    if float(np.linalg.norm(fit.hard_iron_uT)) > MAX_HARD * fit.field_uT:
        why.append(f"the hard iron is over {MAX_HARD:g} times the field: check the units")
    if fit.n < 0.8 * fit.n_total:
        why.append(
            f"{fit.n_total - fit.n} of {fit.n_total} samples lie off the fit: a disturbed log"
        )
    if fit.method != "ellipsoid" and not math.isfinite(field_uT):
        why.append(
            "no site field (set [site] latitude_deg, longitude_deg, date): the vertical "
            "hard iron is unknown (0)"
        )
    return replace(fit, verdict="; ".join(why) or None)


def iron_table(fit: IronFit) -> dict[str, Any]:
    """The calibration file's [mag] table."""
    return {
        "model": "b = soft_iron (R m - hard_iron_uT), m the raw sample, R [mag] mount_rpy_deg, "
        "b the field (uT, body)",
        "method": fit.method,
        "hard_iron_uT": [float(x) for x in fit.hard_iron_uT],
        "soft_iron": [[float(x) for x in row] for row in fit.soft_iron],
        "field_uT": float(fit.field_uT),
        "residual_uT": float(fit.residual_uT),
        "spread": float(fit.spread),
        "n_samples": int(fit.n),
        "n_total": int(fit.n_total),
        "verdict": fit.verdict or "",
    }


def iron_from_table(t: Any, where: str) -> IronFit:
    """A calibration file's [mag] table, checked: InputError naming `where` and the field."""
    if not isinstance(t, dict):
        raise InputError(where, "must be a table")
    try:
        hard = np.asarray(t["hard_iron_uT"], dtype=np.float64)
        soft = np.asarray(t["soft_iron"], dtype=np.float64)
        method = str(t.get("method", "ellipsoid"))
        strength = float(t.get("field_uT", math.nan))
        residual = float(t.get("residual_uT", math.nan))
        cover = float(t.get("spread", math.nan))
        n = int(t.get("n_samples", 0))
        n_total = int(t.get("n_total", n))
        verdict = str(t.get("verdict", "")) or None
    except KeyError as e:
        raise InputError(where, f"needs {e.args[0]}") from None
    except (TypeError, ValueError) as e:
        raise InputError(where, f"not a valid iron calibration: {e}") from None
    if hard.shape != (3,) or not np.isfinite(hard).all():
        raise InputError(where, "hard_iron_uT needs 3 finite numbers (uT)")
    if soft.shape != (3, 3) or not np.isfinite(soft).all():
        raise InputError(where, "soft_iron needs a 3x3 matrix of finite numbers")
    if np.linalg.det(soft) <= 0:
        raise InputError(where, "soft_iron must be invertible and keep the axes' handedness")
    if method not in METHODS:
        raise InputError(where, f"method {method!r} is not one of {', '.join(METHODS)}")
    return IronFit(hard, soft, method, strength, residual, cover, n, n_total, verdict)
