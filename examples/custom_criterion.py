"""Declare a new field-shaping criterion in a few lines and solve with it.

Gradient fitting (3.8) says nothing about the amplitude, and the thesis warns that it can
produce pressures above the 2500 Pa bubble limit: for the case of its figure 3.3
(d|P|^2/dx = d|P|^2/dy = -7e8 Pa^2/m at the array centre) plain gradient fitting reaches
about 3700 Pa. This criterion adds a one-sided penalty on |P| above a ceiling.

Run it as a script, or load it into the CLI, the benchmark and codegen:

    acouman field solve --criteria examples/custom_criterion.py --criterion capped_gradient \
        --point 0,0,0.075:-7e8,-7e8
"""

import casadi as ca

from acouman.problems import OptionSpec, TargetSpec, criterion


@criterion(
    "capped_gradient",
    features=("p", "px", "py"),
    targets=[TargetSpec("gx", "Pa^2/m", "gradient_x"), TargetSpec("gy", "Pa^2/m", "gradient_y")],
    options=[OptionSpec("ceiling", 2400.0, "largest |P| wanted at the point, Pa"),
             OptionSpec("gradient_scale", 1e9, "Pa^2/m per unit residual")],
)
def capped_gradient(f, t, o):
    """Gradient fitting with |P| kept below a ceiling (a one-sided penalty)."""
    return [
        (f.dabs2("x") - t.gx) / o.gradient_scale,
        (f.dabs2("y") - t.gy) / o.gradient_scale,
        ca.fmax(0.0, f.abs2 / o.ceiling**2 - 1.0),
    ]


if __name__ == "__main__":
    from acouman import shape_field

    point, target = [[0.0, 0.0, 0.075]], [[-7e8, -7e8]]
    for name in ("gradient", "capped_gradient"):
        sol = shape_field(point, target, name)
        print(f"{name:16s} status {sol.status:10s} |P| = {sol.amplitudes[0]:6.0f} Pa   "
              f"gradient = {sol.gradients[0, 0]:.3e}, {sol.gradients[0, 1]:.3e} Pa^2/m")
