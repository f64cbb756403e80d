"""Matplotlib rendering of a trial: workspace, coils, sphere, reference, trail, |B| slice, force arrow.

Two panels, millimetres on the axes: a side view (x-z) with the field magnitude
in the plane of the sphere, and a top view (x-y).  ``rgb_array`` frames come
from an off-screen Agg canvas; ``human`` shows the same figure in a window.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING, cast

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from eddy_gym.envs.simulation import EddySimulation

__all__ = ["Renderer"]

_TRAIL = 300
_GRID = 41


class Renderer:
    """Draws trial ``i`` of an :class:`EddySimulation`.

    :param sim: the simulation
    :param human: show a window (pyplot) instead of drawing off-screen only
    :param size: figure size (inches) at 100 dpi
    """

    def __init__(self, sim: EddySimulation, human: bool = False, size: tuple[float, float] = (8.0, 4.0)) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.sim = sim
        self.human = human
        if human:
            import matplotlib.pyplot as plt

            self._plt = plt
            self.fig = plt.figure(figsize=size, dpi=100)
        else:
            self.fig = Figure(figsize=size, dpi=100)
            FigureCanvasAgg(self.fig)
        self.ax_side, self.ax_top = self.fig.subplots(1, 2)
        self.trail: deque[NDArray[np.float64]] = deque(maxlen=_TRAIL)
        ws: NDArray[np.float64] = sim.workspace * 1e3
        self.ws = ws
        self.coils = sim.system.source_positions * 1e3
        self._xs = np.linspace(ws[0, 0], ws[0, 1], _GRID)
        self._zs = np.linspace(ws[2, 0], ws[2, 1], _GRID)

    def clear_trail(self) -> None:
        self.trail.clear()

    def _field_slice(self, i: int, y_mm: float) -> NDArray[np.float64]:
        xx, zz = np.meshgrid(self._xs, self._zs)
        pts = np.stack([xx, np.full_like(xx, y_mm), zz], axis=-1) * 1e-3
        b = self.sim.system.field(pts, self.sim.cur[i])
        return np.linalg.norm(b, axis=-1) * 1e3  # mT

    def draw(self, i: int = 0) -> NDArray[np.uint8]:
        sim = self.sim
        p = sim.pos[i] * 1e3
        ref = sim.ref_pos[i] * 1e3
        self.trail.append(p.copy())
        trail = np.array(self.trail)
        f = sim.force[i]
        radius = sim.radius[i] * 1e3
        ws = self.ws
        for ax, (a, b), title in ((self.ax_side, (0, 2), "side (x-z)"), (self.ax_top, (0, 1), "top (x-y)")):
            ax.clear()
            ax.set_title(f"{title}, t = {sim.t[i]:.1f} s", fontsize=9)
            ax.set_xlabel(f"{'xyz'[a]} (mm)")
            ax.set_ylabel(f"{'xyz'[b]} (mm)")
            ax.plot(
                [ws[a, 0], ws[a, 1], ws[a, 1], ws[a, 0], ws[a, 0]],
                [ws[b, 0], ws[b, 0], ws[b, 1], ws[b, 1], ws[b, 0]],
                "k-",
                lw=1,
            )
            ax.plot(self.coils[:, a], self.coils[:, b], "s", color="tab:orange", ms=9, label="coils")
            if len(trail) > 1:
                ax.plot(trail[:, a], trail[:, b], "-", color="tab:blue", lw=1, alpha=0.7)
            ax.add_patch(_circle((p[a], p[b]), radius, "tab:blue"))
            ax.plot(ref[a], ref[b], "x", color="tab:red", ms=8, mew=2, label="reference")
            norm = np.linalg.norm(f)
            if norm > 0:
                arrow = f / norm * 12.0
                ax.annotate(
                    "",
                    xy=(p[a] + arrow[a], p[b] + arrow[b]),
                    xytext=(p[a], p[b]),
                    arrowprops={"arrowstyle": "->", "color": "tab:green", "lw": 2},
                )
            pad = 12.0
            lo = np.minimum(ws[:, 0], self.coils.min(axis=0)) - pad
            hi = np.maximum(ws[:, 1], self.coils.max(axis=0)) + pad
            ax.set_xlim(lo[a], hi[a])
            ax.set_ylim(lo[b], hi[b])
            ax.set_aspect("equal")
        mag = self._field_slice(i, p[1])
        self.ax_side.imshow(
            mag, origin="lower", extent=(ws[0, 0], ws[0, 1], ws[2, 0], ws[2, 1]), cmap="viridis", alpha=0.6, zorder=0
        )
        self.ax_top.legend(loc="lower right", fontsize=7)
        self.fig.tight_layout()
        self.fig.canvas.draw()
        frame = np.asarray(cast("FigureCanvasAgg", self.fig.canvas).buffer_rgba())[..., :3].copy()
        if self.human:
            self._plt.pause(0.001)
        return frame

    def close(self) -> None:
        if self.human:
            self._plt.close(self.fig)


def _circle(centre: tuple[float, float], radius: float, color: str):
    from matplotlib.patches import Circle

    return Circle(centre, radius, color=color, alpha=0.8)
