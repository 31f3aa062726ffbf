"""Sample images for the documentation: camera frames, masks and sonar fans of each scenario.

python -m onboard.harness.sim.samples docs/sim
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from onboard.harness.sim.core import Simulation
from onboard.harness.sim.scenario import BUILTIN, load_scenario
from onboard.harness.sim.sonar import fan_image


def _overlay(bgr: np.ndarray, ids: np.ndarray, sim: Simulation) -> np.ndarray:
    out = bgr.copy()
    for k in np.unique(ids):
        if k < 0:
            continue
        m = (ids == k).astype(np.uint8)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        colour = tuple(int(c) for c in cv2.applyColorMap(np.uint8([[37 * (k + 1) % 255]]), cv2.COLORMAP_HSV)[0, 0])
        cv2.drawContours(out, contours, -1, colour, 1)
        ys, xs = np.nonzero(m)
        cv2.putText(
            out,
            sim.objects[int(k)].class_name,
            (int(xs.min()), max(10, int(ys.min()) - 3)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.38,
            colour,
            1,
            cv2.LINE_AA,
        )
    return out


def write_samples(out_dir: Path, names: tuple[str, ...] = BUILTIN, per_scenario: int = 3) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name in names:
        sim = Simulation(load_scenario(name))
        T = sim.duration_s
        cands = np.linspace(0.08 * T, 0.92 * T, 24)
        scored = []
        for k, t in enumerate(cands):
            fr = sim.render_frame(float(t), k)
            n = len([v for v in sim.visible_objects(float(t), fr) if v.area > 300])
            scored.append((n, k, float(t), fr))
        picks = sorted(scored, key=lambda s: (-s[0], s[1]))[:per_scenario]
        for j, (_n, _k, _t, fr) in enumerate(sorted(picks, key=lambda s: s[1])):
            p = out_dir / f"{name}_frame{j}.png"
            cv2.imwrite(str(p), fr.bgr)
            written.append(p)
            if j == 0:
                q = out_dir / f"{name}_frame{j}_truth.png"
                cv2.imwrite(str(q), _overlay(fr.bgr, fr.ids, sim))
                written.append(q)
        # sonar fan at the best camera frame
        t_best = picks[0][2]
        st = sim.sonar_settings()
        img = sim.sonar.quantise(sim.render_ping(t_best, st, np.random.default_rng(0)), st, 8)
        fan = fan_image(img, sim.sonar.bearings_rad(st), st.range_resolution_m, 800)
        p = out_dir / f"{name}_sonar_fan.png"
        cv2.imwrite(str(p), fan)
        written.append(p)
    return written


if __name__ == "__main__":
    for path in write_samples(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/sim")):
        print(path)
