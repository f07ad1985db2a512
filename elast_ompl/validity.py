"""The validity check of the latent problem: a state is valid iff it lies in the bounds;
and ``OmplValidity``, a user's own OMPL validity checks as batched calls for ELAST.

Rejection itself happens in the propagator (``propagator.LatentPropagator`` writes a
rejected transition outside the bounds), so the checker stays this simple: OMPL's own
C++ ``satisfiesBounds`` of the state space, bound without any Python wrapper around it.
It is bound to the state space and not to the SpaceInformation on purpose: a checker that
holds the SpaceInformation forms a reference cycle through C++ that no collector breaks,
and the process then ends with nanobind's "leaked instance" warnings.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from ompl import base as ob

from elast_ompl.spaces import write_state

__all__ = ["bounds_checker", "OmplValidity"]


def bounds_checker(space: ob.StateSpace) -> Callable[[ob.State], bool]:
    """``space.satisfiesBounds``, called from C++ with no Python in between (its cost:
    docs/SPEED.md, "The stock planners' propagator")."""
    return space.satisfiesBounds


class OmplValidity:
    """A SpaceInformation's state validity checker and motion validator as ELAST's batched
    ``StateValidity``: a transition z -> z' is valid iff ``si.checkMotion(z, z')`` (which
    checks z' and, through the motion validator, the states between at the space's
    validity-checking resolution).

    One C++ call (and the user's Python checker inside it) per transition, far costlier
    than ELAST's batched checks (docs/SPEED.md): used only when the user set a checker of
    their own (``ELAST`` decides).
    """

    def __init__(self, si):
        self.si = si
        self._from = si.allocState()
        self._to = si.allocState()
        self.n_checks = 0

    def motions_ok(self, z_from: np.ndarray, z_to: np.ndarray) -> np.ndarray:
        """(K, D), (K, D) -> (K,) bool."""
        z_from = np.asarray(z_from, np.float64)
        z_to = np.asarray(z_to, np.float64)
        out = np.empty(z_from.shape[0], bool)
        for k in range(z_from.shape[0]):
            write_state(self._from, z_from[k])
            write_state(self._to, z_to[k])
            out[k] = self.si.checkMotion(self._from, self._to)
        self.n_checks += z_from.shape[0]
        return out

    def states_ok(self, z: np.ndarray) -> np.ndarray:
        """(K, D) -> (K,) bool: ``si.isValid`` of each state."""
        z = np.asarray(z, np.float64)
        out = np.empty(z.shape[0], bool)
        for k in range(z.shape[0]):
            write_state(self._to, z[k])
            out[k] = self.si.isValid(self._to)
        return out

    def close(self) -> None:
        """Drop the OMPL objects (states and the SpaceInformation)."""
        self._from = self._to = self.si = None
