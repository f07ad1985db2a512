"""How much a Metaworld step's hand motion follows its own action, with and without the hand
catching up with its target after each step (``MetaworldCfg.track_substeps``;
docs/ENVIRONMENTS.md, "The hand's lag").

    MUJOCO_GL=egl python examples/metaworld_hand_lag.py [--env Button] [--steps 120]

Per setting: a fresh uniform random action every step from a validation case's start (reset
every 30 steps), the correlation between each action coordinate and the hand's motion in that
step, the least-squares gain (cm of motion per unit of action) and the mean hand speed. Then,
with Metaworld's own dynamics, how far the mocap target runs ahead of the hand after eight
full-speed steps along y, and how far the hand still moves in each of five steps after the
action stops.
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


def coast(name: str) -> tuple[float, list[float]]:
    """Metaworld's dynamics: (target-hand gap in cm after 8 full-speed steps, the hand's
    motion in cm in each of the 5 still steps after them)."""
    env = envs.make(name, track_substeps=0)
    u = env.unwrapped
    try:
        env.reset(options={"task": u.sample_task(np.random.default_rng(1000), None)})
        for _ in range(8):
            env.step(np.array([0, 1, 0, 0], np.float32))
        mw = u._mw
        gap = 100 * float(np.linalg.norm(mw.data.mocap_pos[0] - mw.data.body("hand").xpos))
        moves = []
        for _ in range(5):
            h0 = u.state()[:3].copy()
            _, _, _, _, info = env.step(np.zeros(4, np.float32))
            moves.append(100 * float(np.linalg.norm(info["state"][:3] - h0)))
        return gap, moves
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
    gap, moves = coast(args.env)
    print(f"\nMetaworld's dynamics: after 8 full-speed steps the target is {gap:.1f} cm ahead "
          f"of the hand; with the action stopped the hand still moves "
          f"{', '.join(f'{m:.2f}' for m in moves)} cm in the next five steps")


if __name__ == "__main__":
    main()
