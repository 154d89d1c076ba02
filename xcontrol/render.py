"""Side-by-side stick-figure rendering of a human motion and its retargeted robots.

``xcontrol render --motion FILE --targets A,B --out FILE.gif|png``: each panel shows one
embodiment in its body frame (x forward, y left, z up), seen from the front-left, with the
arms highlighted (left blue, right red). A ``.gif`` animates the clip; a ``.png`` is a grid of
evenly spaced frames (rows) by embodiments (columns). Needs the ``render`` extra (matplotlib,
pillow).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from xcontrol.errors import XControlError
from xcontrol.representation.skeleton import KEYPOINT_INDEX, SEGMENT_LIMBS

_HUMAN_BONES = [(limb.start, limb.end, seg) for seg, limbs in SEGMENT_LIMBS.items()
                for limb in limbs] + [("l_shoulder", "r_shoulder", "TK"), ("l_hip", "r_hip", "TK"),
                                      ("neck", "l_shoulder", "TK"), ("neck", "r_shoulder", "TK"),
                                      ("pelvis", "l_hip", "TK"), ("pelvis", "r_hip", "TK")]
_COLOURS = {"LA": "tab:blue", "RA": "tab:red", "TK": "0.3", "LL": "tab:cyan", "RL": "tab:orange"}


def _import_pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover
        raise XControlError("rendering needs matplotlib: pip install 'xcontrol[render]'") from e
    return plt


def _human_segments(body_kp: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, str]]:
    return [(body_kp[KEYPOINT_INDEX[a]], body_kp[KEYPOINT_INDEX[b]], _COLOURS[s])
            for a, b, s in _HUMAN_BONES]


def _robot_segments(model, q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, str]]:
    pos, parents = model.skeleton_single(q)
    return [(pos[p], pos[i], "0.2") for i, p in enumerate(parents) if p >= 0]


def render(frames: list[list[list[tuple[np.ndarray, np.ndarray, str]]]], titles: list[str],
           out: Path, fps: float, overwrite: bool = False) -> Path:
    """Draw ``frames[t][panel]`` (a list of line segments) to a GIF or PNG.

    Args:
        frames: Per time step, per panel, the (start, end, colour) segments [m].
        titles: One title per panel.
        out: ``.gif`` (animation at ``fps``) or ``.png`` (grid of up to 4 frames).
        fps: Frame rate of the GIF [Hz].
        overwrite: Replace an existing file.
    """
    if out.exists() and not overwrite:
        raise XControlError(f"{out} already exists; pass --force to overwrite it")
    if out.suffix not in (".gif", ".png"):
        raise XControlError(f"{out}: render writes .gif or .png")
    plt = _import_pyplot()
    n_panels = len(titles)
    # One scale per panel over the whole clip, so the figure does not breathe.
    extents = []
    for p in range(n_panels):
        pts = np.array([pt for f in frames for seg in f[p] for pt in seg[:2]])
        centre = (pts.max(0) + pts.min(0)) / 2
        half = max(float((pts.max(0) - pts.min(0)).max()) / 2, 0.2) * 1.1
        extents.append((centre, half))

    def draw(fig, axes, f):
        for p, ax in enumerate(axes):
            ax.cla()
            for a, b, c in f[p]:
                ax.plot([a[0], b[0]], [a[1], b[1]], [a[2], b[2]], color=c, lw=2.5)
            centre, half = extents[p]
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] - half, centre[1] + half)
            ax.set_zlim(centre[2] - half, centre[2] + half)
            ax.set_box_aspect((1, 1, 1))
            ax.view_init(elev=12, azim=25)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_zticks([])
            ax.set_title(titles[p], fontsize=10)

    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".png":
        picks = np.linspace(0, len(frames) - 1, min(4, len(frames))).round().astype(int)
        fig = plt.figure(figsize=(3 * n_panels, 3 * len(picks)))
        for r, t in enumerate(picks):
            axes = [fig.add_subplot(len(picks), n_panels, r * n_panels + p + 1, projection="3d")
                    for p in range(n_panels)]
            draw(fig, axes, frames[t])
        fig.tight_layout()
        fig.savefig(out, dpi=80)
        plt.close(fig)
        return out
    from PIL import Image

    fig = plt.figure(figsize=(3 * n_panels, 3.2))
    axes = [fig.add_subplot(1, n_panels, p + 1, projection="3d") for p in range(n_panels)]
    images = []
    for f in frames:
        draw(fig, axes, f)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=60)
        buf.seek(0)
        images.append(Image.open(buf).convert("P", palette=Image.ADAPTIVE))
    plt.close(fig)
    images[0].save(out, save_all=True, append_images=images[1:],
                   duration=max(20, int(1000 / fps)), loop=0)
    return out


def human_and_robots(world_kp: np.ndarray, names: tuple[str, ...], robots: dict,
                     trajectories: dict[str, np.ndarray]):
    """Panels for a human motion (T, K, 3) world keypoints and robot trajectories."""
    import torch

    from xcontrol.representation.features import human_body_frame, to_body_frame

    kp = torch.tensor(np.asarray(world_kp, dtype=np.float64))
    R, origin = human_body_frame(kp, names)
    body = to_body_frame(kp, R, origin).numpy()
    full = np.full((body.shape[0], len(KEYPOINT_INDEX), 3), np.nan)
    for i, n in enumerate(names):
        full[:, KEYPOINT_INDEX[n]] = body[:, i]
    frames = []
    for t in range(body.shape[0]):
        panels = [[s for s in _human_segments(full[t]) if np.isfinite(s[0]).all()
                   and np.isfinite(s[1]).all()]]
        panels += [_robot_segments(robots[n], trajectories[n][t]) for n in trajectories]
        frames.append(panels)
    return frames
