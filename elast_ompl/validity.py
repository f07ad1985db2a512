"""The validity check of the latent problem: a state is valid iff it lies in the bounds.

Rejection itself happens in the propagator (``propagator.LatentPropagator`` writes a
rejected transition outside the bounds), so the checker stays this simple: OMPL's own
C++ ``satisfiesBounds`` of the state space, bound without any Python wrapper around it.
It is bound to the state space and not to the SpaceInformation on purpose: a checker that
holds the SpaceInformation forms a reference cycle through C++ that no collector breaks,
and the process then ends with nanobind's "leaked instance" warnings.
"""

from __future__ import annotations

from collections.abc import Callable

from ompl import base as ob

__all__ = ["bounds_checker"]


def bounds_checker(space: ob.StateSpace) -> Callable[[ob.State], bool]:
    """``space.satisfiesBounds`` (about 1 us a call from C++, measured)."""
    return space.satisfiesBounds
