"""Shape the field for three balls: one solve with each built-in amplitude criterion.

Shows the library call behind `acouman field solve`, the achieved amplitudes with exact and
with whole-degree phases, and how far the nearest local maximum of |P| lies from each point
(amplitude fitting leaves it off target; the zero-gradient criteria put it on target).
"""

import numpy as np

from acouman import TransducerArray, shape_field
from acouman.field import local_maximum

array = TransducerArray.acouman16()
points = np.array([[0.030, 0.020, 0.075], [-0.025, 0.015, 0.075], [0.000, -0.035, 0.075]])
amplitudes = [2200.0, 1800.0, 2000.0]

for criterion in ("amplitude", "local_max", "true_max"):
    sol = shape_field(points, amplitudes, criterion, array=array)
    offsets = [np.linalg.norm(local_maximum(array, sol.phases, p) - p) * 1e3 for p in points]
    print(f"{criterion:10s} {sol.status:9s} {sol.iterations:2d} iterations "
          f"{sol.solve_time_s * 1e3:6.2f} ms  |P| = {np.round(sol.amplitudes)} Pa, "
          f"with 1-degree phases {np.round(sol.amplitudes_quantised)} Pa, "
          f"maximum off by {np.round(offsets, 3)} mm")
