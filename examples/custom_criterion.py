"""Declare a new field-shaping criterion in a few lines and solve with it.

Amplitude fitting (3.6) fixes |P| at a point and gradient fitting (3.8) its slope; this
criterion asks for both at once: a required amplitude *and* a required gradient of |P|^2,
for example to push a ball with a known pressure level under the bubble limit.

Run it as a script, or load it into the CLI, the benchmark and codegen:

    acouman field solve --criteria examples/custom_criterion.py --criterion level_and_slope \
        --point 0.01,0,0.075:1500,3e8,0
"""

from acouman.problems import OptionSpec, TargetSpec, criterion


@criterion(
    "level_and_slope",
    features=("p", "px", "py"),
    targets=[TargetSpec("amplitude", "Pa", "amplitude"),
             TargetSpec("gx", "Pa^2/m", "gradient_x"), TargetSpec("gy", "Pa^2/m", "gradient_y")],
    options=[OptionSpec("gradient_scale", 1e9, "Pa^2/m per unit residual")],
)
def level_and_slope(f, t, o):
    """A required amplitude and a required gradient of |P|^2 at the same point."""
    a2 = t.amplitude**2
    return [
        (f.abs2 - a2) / a2,
        (f.dabs2("x") - t.gx) / o.gradient_scale,
        (f.dabs2("y") - t.gy) / o.gradient_scale,
    ]


if __name__ == "__main__":
    from acouman import shape_field

    points = [[0.01, 0.0, 0.075], [-0.02, 0.015, 0.075]]
    targets = [[1500.0, 3e8, 0.0], [2000.0, -2e8, 2e8]]
    sol = shape_field(points, targets, "level_and_slope")
    for i in range(2):
        print(f"point {i}: status {sol.status}, |P| = {sol.amplitudes[i]:.1f} Pa (asked {targets[i][0]:.0f}), "
              f"gradient = {sol.gradients[i, 0]:.3e}, {sol.gradients[i, 1]:.3e} Pa^2/m")
