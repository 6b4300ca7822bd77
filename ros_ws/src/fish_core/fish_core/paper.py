"""The paper's reference values (Nishii & Kawashima), in one place for the tools' reports.

Table 4 / Table 5 (rig, section 5.2): per condition the mean x_real while guiding left and right,
their difference and Welch's two-sided p. The simulation study's expectations (section 4.2.2) are
R/R-hat close to 1.0 for p = 0, 0.3, 0.6 at large N and about 0.7 for p = 0.9 at N = 1e7.
"""

from __future__ import annotations

from typing import NamedTuple


class RigResult(NamedTuple):
    mean_left: float
    mean_right: float
    difference: float
    welch_p: float


#: paper Table 4 / Table 5 (rig): mean left, mean right, difference, Welch p
TABLE4: dict[str, RigResult] = {
    'learned': RigResult(0.358, 0.525, 0.166, 1.46e-51),
    'stay_at_edge': RigResult(0.461, 0.562, 0.101, 8.48e-15),
    'no_stimulus': RigResult(0.501, 0.495, -0.006, 5.80e-1),
}

#: section 4.2.2: approximate R / R-hat of the learned policy at N = 1e7, per ignore probability p
STUDY_RATIO_AT_1E7: dict[float, float] = {0.0: 1.0, 0.3: 1.0, 0.6: 1.0, 0.9: 0.7}
