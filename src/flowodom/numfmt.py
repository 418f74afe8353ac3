"""Numbers for people: significant digits instead of fixed decimals (a leaf module, so the
calibration's messages and the evaluation's tables write numbers the same way)."""

from __future__ import annotations

import math


def sig(x: float | None, digits: int = 3, sign: bool = False) -> str:
    """`x` to `digits` significant digits: fixed-point for 1e-3 <= |x| < 1e5, else as
    mantissa and exponent (1.4e-5); "-" for None or NaN. `sign` writes a leading +."""
    if x is None or not math.isfinite(x):
        return "-"
    if x == 0:
        return "0"
    plus = "+" if sign and x > 0 else ""
    # The magnitude of the rounded value: 99.97 to 3 digits is 100, not 100.0.
    rounded = float(f"{x:.{digits - 1}e}")
    mag = math.floor(math.log10(abs(rounded if math.isfinite(rounded) else x)))
    if -3 <= mag < 5:
        return f"{plus}{x:.{max(0, digits - 1 - mag)}f}"
    m, e = f"{x:.{digits - 1}e}".split("e")
    return f"{plus}{m}e{int(e)}"


def polynomial(coefficients: list[float], var: str = "h", digits: int = 4) -> str:
    """`1.261 - 0.840 h + 0.982 h^2`: terms in rising powers, zero terms left out, each
    coefficient to `digits` significant digits with its sign as the operator."""
    terms: list[str] = []
    for k, c in enumerate(coefficients):
        if c == 0 and (k > 0 or any(coefficients[1:])):
            continue
        power = "" if k == 0 else f" {var}" if k == 1 else f" {var}^{k}"
        text = sig(abs(c), digits) + power
        if not terms:
            terms.append(("-" if c < 0 else "") + text)
        else:
            terms.append(("- " if c < 0 else "+ ") + text)
    return " ".join(terms) or "0"
