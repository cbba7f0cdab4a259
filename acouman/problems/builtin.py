"""The built-in field-shaping criteria (thesis 3.2), declared symbolically.

Every residual is scaled to be dimensionless: amplitudes by A^2, gradients of |P|^2 by
k A^2 (the size of the gradient one radian of phase away from a focus of amplitude A) or by
the gradient cap, curvatures by k^2 A^2. Unscaled residuals of 1e6 to 1e18 Pa^2 make general
solvers fail and make a single tolerance meaningless.
"""

from __future__ import annotations

import casadi as ca

from ..array import GRADIENT_CAP
from .registry import OptionSpec, TargetSpec, criterion

AMPLITUDE = TargetSpec("amplitude", "Pa", "amplitude", "required amplitude |P| at the point")
GX = TargetSpec("gx", "Pa^2/m", "gradient_x", "required d|P|^2/dx at the point")
GY = TargetSpec("gy", "Pa^2/m", "gradient_y", "required d|P|^2/dy at the point")


@criterion("amplitude", features=("p",), targets=[AMPLITUDE])
def amplitude(f, t, o):
    """Amplitude fitting (3.6): |P|^2 = A^2 at each point."""
    a2 = t.amplitude**2
    return (f.abs2 - a2) / a2


@criterion(
    "local_max",
    features=("p", "px", "py"),
    targets=[AMPLITUDE],
    options=[OptionSpec("wp", 1.0, "weight of the amplitude term against the zero gradient (3.7)", gt=0)],
)
def local_max(f, t, o):
    """Amplitude with zero spatial gradient in x and y (3.7), the thesis's first-order maximum."""
    a2 = t.amplitude**2
    g = f.k * a2
    return [ca.sqrt(o.wp) * (f.abs2 - a2) / a2, f.dabs2("x") / g, f.dabs2("y") / g]


@criterion(
    "gradient",
    features=("p", "px", "py"),
    targets=[GX, GY],
    options=[
        OptionSpec("gradient_scale", GRADIENT_CAP, "Pa^2/m that count as one unit of residual", gt=0),
        OptionSpec("ceiling", 2450.0, "largest |P| allowed at the point, Pa (a one-sided penalty; "
                   "set it high, e.g. 1e9, for the bare criterion 3.8)", gt=0),
    ],
)
def gradient(f, t, o):
    """Gradient fitting (3.8), with |P| at the point kept below a ceiling (the 2500 Pa bubble limit)."""
    # (3.8) alone reaches about 3.7 kPa for the case of the thesis's figure 3.3; the thesis
    # warns that this breaks the water surface. The penalty is zero below the ceiling, so the
    # criterion is (3.8) wherever (3.8) is safe.
    return [
        (f.dabs2("x") - t.gx) / o.gradient_scale,
        (f.dabs2("y") - t.gy) / o.gradient_scale,
        ca.fmax(0.0, f.abs2 / o.ceiling**2 - 1.0),
    ]


@criterion(
    "true_max",
    features=("p", "px", "py", "pxx", "pyy", "pxy"),
    targets=[AMPLITUDE],
    options=[
        OptionSpec("wp", 1.0, "weight of the amplitude term", gt=0),
        OptionSpec(
            "curvature",
            0.05,
            "required curvature: the xy Hessian of |P|^2 must have every eigenvalue below "
            "-curvature * k^2 A^2 (a lone focus of the 16x16 array reaches about -0.25)",
            ge=0,
        ),
        OptionSpec("wh", 1.0, "weight of the curvature term", ge=0),
    ],
)
def true_max(f, t, o):
    """A true local maximum (3.2.2): amplitude, zero gradient and a negative-definite xy Hessian."""
    a2 = t.amplitude**2
    g = f.k * a2
    h = f.k * f.k * a2
    hxx, hyy, hxy = f.d2abs2("x", "x") / h, f.d2abs2("y", "y") / h, f.d2abs2("x", "y") / h
    # Largest eigenvalue of the 2x2 Hessian; the tiny constant keeps the square root smooth.
    lam = 0.5 * (hxx + hyy) + ca.sqrt(0.25 * (hxx - hyy) ** 2 + hxy**2 + 1e-12)
    return [
        ca.sqrt(o.wp) * (f.abs2 - a2) / a2,
        f.dabs2("x") / g,
        f.dabs2("y") / g,
        o.wh * ca.fmax(0.0, lam + o.curvature),
    ]
