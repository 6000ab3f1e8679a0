"""Allen-Cahn in an L-shaped room, P1 finite elements (M y' = f). Study it with
``python -m workbench study docs/examples/fem_allen_cahn.py:make_problem --methods Ricc,PODadj
--ranks 2,3,4`` (BT needs ``--bt-shift`` above the origin's growth rate)."""
import numpy as np

from problems.fem import FESpace, fem_problem


def make_problem(refine: int = 6):
    """n = 12033 unknowns at refine=6 (705 at 4, 161 at 3); the origin is unstable."""
    room = FESpace("lshape", refine, element="P1", boundary="dirichlet")  # (-1,1)^2 minus (0,1)^2
    return fem_problem(
        room, nu=0.08, reaction=lambda w: w - w**3,  # w_t = nu Lap w + w - w^3
        control_regions=(((-0.8, -0.4), (-0.8, -0.4)),),  # actuator patch, lower-left arm
        output_region=((-0.8, -0.4), (0.4, 0.8)),  # mean over a patch of the upper-left arm
        weights=(10.0, 0.01), control_bounds=(-5.0, 5.0), discount=0.1,  # cost 10 z^2 + 0.01 u^2
        initial_states={"bump": lambda x, y: 0.5 * (1 - x**2) * (1 - y**2)},
        name="allen_cahn_lshape_file",
    )


def coarse():
    """The same problem on a coarse mesh (n = 161), for tests."""
    return make_problem(refine=3)
