"""The latent state space, the action space, and the one array <-> OMPL converter.

Every conversion between numpy latents/actions and OMPL states/controls/paths goes through
this module. It also encodes what was measured about the ompl 2.0.1 nanobind bindings:

* ``ob.State`` has no constructor; ``si.allocState()`` returns a state that Python frees
  correctly. (``space.allocState()``, ``si.allocControl()`` and ``si.cloneState()`` leak
  their value arrays when Python drops them, about 100 B each: not used here.)
* A state's values copy out with one slice, ``s[0:D]`` (a list; there is no numpy view),
  and in with ``s[0:D] = list``; a control has only per-index access.
* Scratch controls come from a C++-owned ``oc.PathControl`` (``random()`` allocates them,
  the path frees them), so building a path allocates nothing that can leak.
* A validity checker or propagator that holds the SpaceInformation (``si.satisfiesBounds``)
  makes a reference cycle through C++ that Python's collector cannot see: the objects
  survive to exit and nanobind prints "leaked instance" pages. Hold the state space instead.
* ``ProblemDefinition.getStartState(i)`` hands Python ownership of the start state, which
  then frees it: the next call crashes. Read start states with
  ``planner.getPlannerInputStates().nextStart()`` instead.
"""

from __future__ import annotations

import numpy as np
from ompl import base as ob
from ompl import control as oc

from elast_ompl.protocols import Calibration

__all__ = [
    "PROPAGATION_STEP_SIZE",
    "arrays_to_path",
    "make_control_space",
    "make_space_information",
    "make_state_space",
    "new_state",
    "path_to_arrays",
    "read_state",
    "set_model_steps",
    "write_state",
]

#: OMPL's propagation step size of the latent problem: one control step is one model step,
#: so a control's duration (in steps times this) counts model steps (``LatentPropagator``)
PROPAGATION_STEP_SIZE = 1.0


def _bounds(low: np.ndarray, high: np.ndarray) -> ob.RealVectorBounds:
    b = ob.RealVectorBounds(len(low))
    b.low = [float(v) for v in low]
    b.high = [float(v) for v in high]
    b.check()
    return b


def make_state_space(calibration: Calibration, dim: int) -> ob.RealVectorStateSpace:
    """RealVectorStateSpace(D) bounded by the calibration's z_low / z_high."""
    cal = Calibration.from_any(calibration)
    low = np.asarray(cal.z_low, np.float64).reshape(-1)
    high = np.asarray(cal.z_high, np.float64).reshape(-1)
    if low.shape != (dim,) or high.shape != (dim,):
        raise ValueError(f"calibration bounds have shapes {low.shape}, {high.shape}; the "
                         f"latent has {dim} dimensions")
    space = ob.RealVectorStateSpace(dim)
    space.setBounds(_bounds(low, high))
    return space


def make_control_space(space: ob.StateSpace, low: np.ndarray, high: np.ndarray
                       ) -> oc.RealVectorControlSpace:
    """RealVectorControlSpace over the model's action bounds."""
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    cspace = oc.RealVectorControlSpace(space, int(low.shape[0]))
    cspace.setBounds(_bounds(low, high))
    return cspace


def set_model_steps(si: oc.SpaceInformation, min_duration: int = 1, max_duration: int = 1
                    ) -> None:
    """One control step = one model step (``PROPAGATION_STEP_SIZE``), a control held for
    ``min_duration`` to ``max_duration`` of them (ELAST's held expansions)."""
    si.setPropagationStepSize(PROPAGATION_STEP_SIZE)
    si.setMinMaxControlDuration(int(min_duration), int(max_duration))


def make_space_information(space: ob.StateSpace, cspace: oc.ControlSpace
                           ) -> oc.SpaceInformation:
    """One control = one model step: propagation step 1, control duration exactly 1."""
    si = oc.SpaceInformation(space, cspace)
    set_model_steps(si)
    return si


def read_state(state: ob.State, dim: int) -> np.ndarray:
    """An OMPL real-vector state -> (D,) float32."""
    return np.asarray(state[0:dim], np.float32)


def write_state(state: ob.State, z: np.ndarray) -> None:
    """(D,) values -> an OMPL real-vector state, in place."""
    z = np.asarray(z, np.float64).reshape(-1)
    state[0: z.shape[0]] = z.tolist()


def new_state(si: ob.SpaceInformation, z: np.ndarray) -> ob.State:
    """A fresh state holding z, owned (and freed) by Python."""
    s = si.allocState()
    write_state(s, z)
    return s


def path_to_arrays(path: oc.PathControl, dim: int, action_dim: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An oc.PathControl -> latents (L, D) float32, actions (L-1, A) float32,
    durations (L-1,) float64 (in propagation steps times the step size)."""
    n = path.getStateCount()
    latents = np.array([path.getState(i)[0:dim] for i in range(n)], np.float32).reshape(n, dim)
    m = path.getControlCount()
    actions = np.zeros((m, action_dim), np.float32)
    for i in range(m):
        c = path.getControl(i)
        actions[i] = [c[j] for j in range(action_dim)]
    durations = np.array([path.getControlDuration(i) for i in range(m)], np.float64)
    return latents, actions, durations


def arrays_to_path(si: oc.SpaceInformation, latents: np.ndarray, actions: np.ndarray,
                   duration: float | None = None) -> oc.PathControl:
    """latents (L, D), actions (L-1, A) -> an oc.PathControl (states and controls copied).

    ``duration`` defaults to the propagation step size (one control = one model step).
    """
    latents = np.asarray(latents, np.float64)
    actions = np.asarray(actions, np.float64)
    if latents.ndim != 2 or actions.ndim != 2 or actions.shape[0] != latents.shape[0] - 1:
        raise ValueError(f"need latents (L, D) and actions (L-1, A), got {latents.shape} and "
                         f"{actions.shape}")
    step = si.getPropagationStepSize() if duration is None else float(duration)
    dim, adim = latents.shape[1], actions.shape[1]
    # A scratch state and control that C++ allocates and frees: random() on a path over a
    # bare SpaceInformation of the same spaces (no propagator, so no model call is made).
    scratch_si = oc.SpaceInformation(si.getStateSpace(), si.getControlSpace())
    scratch = oc.PathControl(scratch_si)
    scratch.random()
    state, control = scratch.getState(0), scratch.getControl(0)
    path = oc.PathControl(si)
    state[0:dim] = latents[0].tolist()
    path.append(state)
    for i in range(actions.shape[0]):
        state[0:dim] = latents[i + 1].tolist()
        for j in range(adim):
            control[j] = float(actions[i, j])
        path.append(state, control, step)
    return path
