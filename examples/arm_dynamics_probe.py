# ruff: noqa: E501, E702, UP031
"""PlanarArm one-step dynamics probe: the ensemble-mean error over d_avg on fresh held-out
transitions, split by blocked / free steps and by bands of |q1| and |q2| (docs/MODELS.md,
"The arm tasks").

    python examples/arm_dynamics_probe.py models/PlanarArm
"""
import sys

import numpy as np

import envs
import training

m = training.load_bundle(sys.argv[1])
envs.collect("PlanarArm", "runs/heldout/PlanarArm_probe", episodes=200, seed=10_000, progress=False)
ds = envs.load_dataset("runs/heldout/PlanarArm_probe", "PlanarArm")
n, t1 = ds.obs.shape[:2]
errs, blocked, dq_all, aa = [], [], [], []
for ci in np.unique(ds.context_index):
    eps = np.flatnonzero(ds.context_index == ci)
    b = m.bind_context(ds.context_images[ci])
    z = b.encode(ds.obs[eps].reshape(-1, 64, 64, 3)).reshape(len(eps), t1, -1)
    zz, zn = z[:, :-1].reshape(-1, z.shape[-1]), z[:, 1:].reshape(-1, z.shape[-1])
    a = ds.actions[eps].reshape(-1, 2)
    pred = b.predict(zz, a).mean(0)
    errs.append(np.linalg.norm(pred - zn, axis=1))
    q = ds.states[eps][..., :2]
    dq = (q[:, 1:] - q[:, :-1]).reshape(-1, 2)
    cmd = a * 0.15
    prog = np.linalg.norm(dq, axis=1) / (np.linalg.norm(cmd, axis=1) + 1e-9)
    blocked.append(prog < 0.5)
    dq_all.append(dq)
    aa.append(a)
err = np.concatenate(errs) / m.calibration.d_avg
bl = np.concatenate(blocked)
print("one-step err/d_avg all %.3f free %.3f blocked %.3f; blocked fraction %.3f" % (err.mean(), err[~bl].mean(), err[bl].mean(), bl.mean()))
dq = np.concatenate(dq_all); a = np.concatenate(aa)
print("mean |dq| %.3f, |cmd| %.3f" % (np.linalg.norm(dq,axis=1).mean(), np.linalg.norm(a*0.15,axis=1).mean()))
# error vs q2 magnitude
q = ds.states[..., :2][:, :-1].reshape(-1, 2)
for lo, hi in ((0, 1), (1, 2), (2, 2.8)):
    s = (np.abs(q[:, 1]) >= lo) & (np.abs(q[:, 1]) < hi)
    print("|q2| in [%g,%g): n %d err %.3f" % (lo, hi, s.sum(), err[s].mean()))
q1 = np.abs(q[:, 0])
for lo, hi in ((0, 1.5), (1.5, 2.5), (2.5, 2.9), (2.9, 3.2)):
    s = (q1 >= lo) & (q1 < hi)
    print("|q1| in [%g,%g): n %d err %.3f" % (lo, hi, s.sum(), err[s].mean()))
