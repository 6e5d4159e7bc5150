"""Frames of a farm: the hub-height wind field from above, and reference vs farm power.

Drawn off-screen with matplotlib's Agg canvas on a private :class:`~matplotlib.figure.Figure`
(no pyplot global state), so ``rgb_array`` works headless and in worker processes. Only
``human`` mode touches pyplot, to open a window. Rendering is never in the step path: the
env keeps a short history of (time, reference, power) and draws on ``render()``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from typing import Any

import numpy as np

__all__ = ["RENDER_MODES", "FarmRenderer", "check_render_mode", "display_available"]

RENDER_MODES: tuple[str, ...] = ("rgb_array", "human")


def display_available() -> bool:
    """True if a window can plausibly be opened (a display on Linux; always on macOS and Windows)."""
    if sys.platform.startswith(("darwin", "win")):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_render_mode(render_mode: str | None) -> str | None:
    """Validate a render mode at construction time; ``human`` needs a display."""
    if render_mode is None:
        return None
    if render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode: expected None or one of {list(RENDER_MODES)}, got {render_mode!r}")
    if render_mode == "human" and not display_available():
        raise RuntimeError(
            "render_mode='human' needs a display, and none was found (DISPLAY and WAYLAND_DISPLAY are unset); "
            "use render_mode='rgb_array' to get frames as arrays"
        )
    return render_mode


class FarmRenderer:
    """Draws one farm of an :class:`~apc_env.envs.episodes.EpisodeBatch` into an RGB array."""

    history_steps = 1200
    """Steps of (time, reference, power) kept for the right panel (120 s at 0.1 s)."""

    def __init__(self, turbine_xy_m: np.ndarray, rated_power_w: float, size_px: tuple[int, int] = (960, 400)) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.xy = np.asarray(turbine_xy_m, dtype=float)
        self.rated_power_w = float(rated_power_w)
        dpi = 80
        self.fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax_field = self.fig.add_subplot(1, 2, 1)
        self.ax_power = self.fig.add_subplot(1, 2, 2)
        d = 126.0
        x0, x1 = self.xy[:, 0].min() - 2 * d, self.xy[:, 0].max() + 4 * d
        y0, y1 = self.xy[:, 1].min() - 2 * d, self.xy[:, 1].max() + 2 * d
        nx = 120
        ny = max(int(nx * (y1 - y0) / (x1 - x0)), 20)
        self.extent = (x0, x1, y0, y1)
        self.grid_x, self.grid_y = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny))
        self._image = None
        self._window = None

    def frame(self, batch: Any, farm: int, history: Iterable[tuple[float, float, float]] | None) -> np.ndarray:
        """The (H, W, 3) uint8 frame of farm ``farm`` of ``batch`` now."""
        self._draw_field(batch, farm)
        self._draw_power(history or ())
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()

    def _draw_field(self, batch: Any, farm: int) -> None:
        ax = self.ax_field
        ax.clear()
        state = batch.state
        scenario = batch.scenarios[farm]
        u = scenario.wind.wind_speed_m_s
        field = batch.model.hub_height_field(state, farm, self.grid_x, self.grid_y)
        ax.imshow(field, origin="lower", extent=self.extent, cmap="viridis", vmin=0.4 * u, vmax=1.05 * u, aspect="equal")
        phi = np.deg2rad(scenario.wind.wind_direction_deg)
        across = np.array([np.cos(phi), -np.sin(phi)]) * 63.0  # rotor disk seen from above, radius 63 m
        for x, y in self.xy:
            ax.plot([x - across[0], x + across[0]], [y - across[1], y + across[1]], color="black", lw=2.5, zorder=2)
        power = state.power_w[farm]
        sat = state.saturated[farm]
        colours = np.where(sat, "tab:red", "white")
        sizes = 15.0 + 100.0 * np.clip(power / self.rated_power_w, 0.0, 1.2)
        ax.scatter(self.xy[:, 0], self.xy[:, 1], s=sizes, c=colours, edgecolors="black", zorder=3)
        for i, (x, y) in enumerate(self.xy):
            ax.annotate(f"{power[i] / 1e6:.2f}", (x, y), xytext=(6, 6), textcoords="offset points", color="white", fontsize=8)
        x0, x1, y0, y1 = self.extent
        span = 0.12 * (x1 - x0)
        ax.annotate(
            "", xy=(x0 + 0.1 * (x1 - x0) - np.sin(phi) * span, y1 - 0.1 * (y1 - y0) - np.cos(phi) * span),
            xytext=(x0 + 0.1 * (x1 - x0), y1 - 0.1 * (y1 - y0)), arrowprops={"arrowstyle": "->", "color": "white"},
        )
        t = float(batch.time_grid_s[batch.steps[farm]])
        ax.set_title(f"hub-height wind, ambient {u:.2f} m/s, t = {t:.1f} s (MW; red: saturated)", fontsize=9)
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")

    def _draw_power(self, history: Iterable[tuple[float, float, float]]) -> None:
        ax = self.ax_power
        ax.clear()
        h = np.array(list(history), dtype=float).reshape(-1, 3)
        if len(h):
            ax.plot(h[:, 0], h[:, 1] / 1e6, color="black", lw=1.5, label="reference")
            ax.plot(h[:, 0], h[:, 2] / 1e6, color="tab:blue", lw=1.2, label="farm power")
            ax.legend(loc="lower left", fontsize=8)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("farm power (MW)")
        ax.set_title("farm reference and power", fontsize=9)
        ax.grid(True, alpha=0.3)
        self.fig.tight_layout()

    def show(self, frame: np.ndarray) -> None:
        """Show a frame in a matplotlib window (``human`` mode)."""
        import matplotlib.pyplot as plt

        if self._window is None:
            self._window = plt.figure("apc_env WakedFarm")
            self._image = self._window.add_subplot(1, 1, 1).imshow(frame)
            self._window.axes[0].set_axis_off()
        else:
            self._image.set_data(frame)
        plt.pause(0.001)

    def close(self) -> None:
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window)
            self._window = None
