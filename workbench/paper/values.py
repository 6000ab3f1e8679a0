"""The numbers printed in the paper's Tables 1 and 2 (docs/method.md, section 3), for comparison."""

from __future__ import annotations

__all__ = ["TABLE1", "TABLE2"]

#: Table 1: mean relative error of v_hat against x'Px, by method and rank l.
TABLE1 = {
    "POD": {1: 0.6426, 2: 0.5634, 3: 0.3297, 4: 0.3752},
    "PODadj": {1: 0.8144, 2: 0.4008, 3: 0.1036, 4: 0.0959},
    "BT": {1: 0.9971, 2: 0.8271, 3: 0.7387, 4: 0.5848},
    "Ricc": {1: 0.5472, 2: 0.1363, 3: 0.0711, 4: 0.0566},
}

#: Table 2: closed-loop cost of each feedback, by method, initial state and rank l; LQR.
TABLE2 = {
    "Ricc": {"x01": {1: 0.2962, 2: 0.2958, 3: 0.2955, 4: 0.2956},
             "x02": {1: 0.3789, 2: 0.3786, 3: 0.3786, 4: 0.3785}},
    "POD": {"x01": {1: 0.3926, 2: 0.3171, 3: 0.3112, 4: 0.3006},
            "x02": {1: 0.4197, 2: 0.3817, 3: 0.3802, 4: 0.3790}},
    "BT": {"x01": {1: 0.2981, 2: 0.3169, 3: 0.3297, 4: 0.3260},
           "x02": {1: 0.3785, 2: 0.3987, 3: 0.4115, 4: 0.4080}},
    "PODadj": {"x01": {1: 0.2960, 2: 0.2958, 3: 0.2955, 4: 0.2953},
               "x02": {1: 0.3786, 2: 0.3786, 3: 0.3786, 4: 0.3786}},
    "LQR": {"x01": 0.2959, "x02": 0.3786},
}
