"""Singularity and workspace map (paper section 5): DM1..DM4, det(J^T J), condition number.

Everything is evaluated on a regular grid of ZYX angles in one vectorised pass (no Python loop
per pose). :func:`plot_workspace_map` draws the measures over (theta_x, theta_y) for a few
theta_z slices, the way the paper's Fig. 4 shows the minor determinants.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from shoulder_opt._plotting import pyplot, save_figure
from shoulder_opt._validation import as_finite_scalar, as_integer, read_only, real_array, require_type
from shoulder_opt.errors import InputError
from shoulder_opt.kinematics.robot import (
    HydraulicShoulder,
    conditioning_from_jacobian,
    minor_determinants_from_jacobian,
)

#: measure name -> (label for plots, unit)
MEASURES = {
    "DM1": ("DM1 (leg 1 removed)", "m^3/rad^3"),
    "DM2": ("DM2 (leg 2 removed)", "m^3/rad^3"),
    "DM3": ("DM3 (leg 3 removed)", "m^3/rad^3"),
    "DM4": ("DM4 (leg 4 removed)", "m^3/rad^3"),
    "det_JtJ": ("det(J^T J)", "m^6/rad^6"),
    "condition_number": ("condition number of J", "1"),
    "sigma_min": ("sigma_min(J)", "m/rad"),
    "lengths_min": ("shortest leg", "m"),
    "lengths_max": ("longest leg", "m"),
}


@dataclass(frozen=True)
class WorkspaceMap:
    """Kinematic measures on the grid ``theta_x x theta_y x theta_z``.

    Attributes:
        axis: grid values of each angle. Shape (n,) [rad].
        values: measure name (see :data:`MEASURES`) -> array of shape (n, n, n), indexed
            ``[i_x, i_y, i_z]``.
    """

    axis: np.ndarray
    values: dict

    def __post_init__(self) -> None:  # read-only copies: the map is a value
        object.__setattr__(self, "axis", read_only(self.axis))
        object.__setattr__(self, "values", MappingProxyType({k: read_only(v) for k, v in self.values.items()}))

    def summary(self) -> dict:
        """Measure name -> ``(min, max)`` over the grid; for DM_i also the smallest ``|DM_i|``."""
        out: dict[str, float | tuple[float, float]] = {}
        for name, arr in self.values.items():
            out[name] = (float(np.min(arr)), float(np.max(arr)))
            if name.startswith("DM"):
                out[name + "_absmin"] = float(np.min(np.abs(arr)))
        return out


def workspace_map(robot: HydraulicShoulder, resolution: int = 41, limit: float | None = None) -> WorkspaceMap:
    """Evaluate the singularity measures on a ``resolution^3`` grid over ``[-limit, limit]^3``.

    Args:
        robot: the shoulder.
        resolution: points per angle (>= 2).
        limit: half-width of the grid [rad]; default the workspace limit.
    """
    require_type(robot, HydraulicShoulder, "robot")
    as_integer(resolution, "resolution", 2, 1000, what="(resolution^3 poses)")
    if limit is None:
        limit = robot.geometry.workspace_limit
    limit = as_finite_scalar(limit, "limit", "rad")
    if not (np.isfinite(limit) and 0 < limit < np.pi / 2):
        raise InputError(f"limit must lie in (0, pi/2) [rad], got {limit}")
    axis = np.linspace(-limit, limit, int(resolution))
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    state = robot.legs(grid)
    DM = minor_determinants_from_jacobian(state.J)
    cond = conditioning_from_jacobian(state.J)
    shape = (len(axis),) * 3
    values = {f"DM{i + 1}": DM[:, i].reshape(shape) for i in range(4)}
    values["det_JtJ"] = cond.det_JtJ.reshape(shape)
    values["condition_number"] = cond.condition_number.reshape(shape)
    values["sigma_min"] = cond.sigma_min.reshape(shape)
    values["lengths_min"] = state.lengths.min(axis=1).reshape(shape)
    values["lengths_max"] = state.lengths.max(axis=1).reshape(shape)
    return WorkspaceMap(axis=axis, values=values)


def plot_workspace_map(
    wmap: WorkspaceMap,
    path: str | Path,
    measures: Sequence[str] = ("DM1", "DM2", "DM3", "DM4", "det_JtJ", "condition_number"),
    z_slices_deg: Sequence[float] = (-30.0, 0.0, 30.0),
) -> Path:
    """Plot each measure over (theta_x, theta_y) [deg] at the theta_z slices nearest ``z_slices_deg``.

    One row per measure, one column per slice, a colour bar per row; zero level of each minor
    determinant drawn as a black contour (where that three-leg mechanism is singular). Writes a PNG.
    """
    require_type(wmap, WorkspaceMap, "wmap")
    if not isinstance(path, (str, Path)):
        raise InputError(f"path must be a file path (str or Path), got {type(path).__name__}")
    if isinstance(measures, str) or not measures or not all(isinstance(m, str) for m in measures):
        raise InputError(f"measures must be a non-empty sequence of names of {sorted(wmap.values)}, got {measures!r}")
    unknown = [m for m in measures if m not in wmap.values]
    if unknown:
        raise InputError(f"unknown measures {unknown}; available: {sorted(wmap.values)}")
    slices = real_array(z_slices_deg, "z_slices_deg", "(k,)", "deg")
    if slices.ndim != 1 or slices.size == 0 or not np.all(np.isfinite(slices)):
        raise InputError(f"z_slices_deg must be a non-empty list of finite angles [deg], got {z_slices_deg!r}")
    plt = pyplot()
    deg = np.degrees(wmap.axis)
    iz = [int(np.argmin(np.abs(deg - z))) for z in slices]
    fig, axes = plt.subplots(
        len(measures), len(iz), figsize=(3.4 * len(iz) + 1.4, 2.9 * len(measures)), squeeze=False, layout="constrained"
    )
    for r, name in enumerate(measures):
        arr = wmap.values[name]
        vmin, vmax = float(arr.min()), float(arr.max())
        cmap = "viridis"
        if name.startswith("DM"):
            bound = max(abs(vmin), abs(vmax))
            vmin, vmax, cmap = -bound, bound, "RdBu_r"
        for c, k in enumerate(iz):
            ax = axes[r, c]
            data = arr[:, :, k].T  # rows: theta_y, columns: theta_x
            mesh = ax.pcolormesh(deg, deg, data, shading="auto", cmap=cmap, vmin=vmin, vmax=vmax)
            if name.startswith("DM"):
                noise = 1e-9 * max(abs(vmin), abs(vmax))  # round-off level of a zero minor
                if np.all(np.abs(data) <= noise):
                    ax.text(0, 0, f"{name} = 0\non this slice", ha="center", va="center", fontsize=9)
                elif data.min() < -noise and data.max() > noise:
                    ax.contour(deg, deg, data, levels=[0.0], colors="k", linewidths=1.2)
            ax.set_title(f"{MEASURES[name][0]}, theta_z = {deg[k]:.0f} deg", fontsize=8)
            ax.set_xlabel("theta_x [deg]")
            ax.set_ylabel("theta_y [deg]")
            ax.set_aspect("equal")
        fig.colorbar(mesh, ax=list(axes[r]), label=f"{name} [{MEASURES[name][1]}]", shrink=0.95)
    fig.suptitle("Hydraulic Shoulder: singularity measures over the workspace (black: DM_i = 0)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, path)
