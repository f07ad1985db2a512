"""How much a Metaworld step's hand motion follows its own action, with and without the hand
catching up with its target after each step (``MetaworldCfg.track_substeps``;
docs/ENVIRONMENTS.md, "The hand's lag").

    MUJOCO_GL=egl python examples/metaworld_hand_lag.py [--env Button] [--steps 120]

Per setting: a fresh uniform random action every step from a validation case's start (reset
every 30 steps), the correlation between each action coordinate and the hand's motion in that
step, the least-squares gain (cm of motion per unit of action) and the mean hand speed.
"""

from __future__ import annotations

import argparse

import numpy as np

import envs


def measure(name: str, substeps: int, steps: int) -> tuple[np.ndarray, np.ndarray, float]:
    env = envs.make(name, track_substeps=substeps)
    u = env.unwrapped
    try:
        rng = np.random.default_rng(0)
        task = u.sample_task(np.random.default_rng(1000), None)
        env.reset(options={"task": task})
        acts, moves = [], []
        for t in range(steps):
            a = rng.uniform(-1, 1, 4).astype(np.float32)
            h0 = u.state()[:3].copy()
            _, _, term, _, info = env.step(a)
            acts.append(a[:3])
            moves.append(100 * (info["state"][:3] - h0))
            if term or t % 30 == 29:
                env.reset(options={"task": task})
        A, D = np.array(acts), np.array(moves)
        corr = np.array([np.corrcoef(A[:, i], D[:, i])[0, 1] for i in range(3)])
        gain = np.array([np.linalg.lstsq(A[:, i:i + 1], D[:, i], rcond=None)[0][0]
                         for i in range(3)])
        return corr, gain, float(np.linalg.norm(D, axis=1).mean())
    finally:
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="Button")
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--substeps", default="0,15,25,40,80")
    args = ap.parse_args()
    print("| track_substeps | corr(a, hand step) x, y, z | gain (cm per unit) x, y, z | "
          "mean hand step |")
    print("|---|---|---|---|")
    for n in (int(s) for s in args.substeps.split(",")):
        corr, gain, speed = measure(args.env, n, args.steps)
        print(f"| {n} | {', '.join(f'{c:.2f}' for c in corr)} | "
              f"{', '.join(f'{g:.2f}' for g in gain)} | {speed:.2f} cm |")


if __name__ == "__main__":
    main()
