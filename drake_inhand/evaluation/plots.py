"""The paper's figure (Figs. 6, 8, 9): object displacement against time, truth dashed,
estimate solid with its 3σ band, and the contacts with their forces below.

Displacements are in the palm frame P from the first true pose (or, without truth, the first
estimate): position in mm, orientation as the rotation vector of R(t) R(0)ᵀ in degrees.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_inhand.estimation.se3 import log_so3
from drake_inhand.logs.atomic_files import atomic_output

AXES = ("x", "y", "z")
COLOURS = ("tab:red", "tab:green", "tab:blue")


def displacements(X: np.ndarray, X_0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) position change (m) and (N, 3) rotation vector of R R_0ᵀ (rad), both in P."""
    position = X[:, :3, 3] - X_0[:3, 3]
    rotation = np.array([log_so3(R @ X_0[:3, :3].T) for R in X[:, :3, :3]])
    return position, rotation


def plot_run(path, t, X_PO, P_pose, num_contacts, forces, link_names, *, truth_t=None,
             X_PO_true=None, title: str = "") -> Path:
    """Writes the figure to ``path`` as PNG with matplotlib's Agg backend, whatever its
    suffix (no suffix is added), atomically (the folder created if missing); returns ``path``.

    ``t`` (N,), ``X_PO`` (N, 4, 4), ``P_pose`` (N, 6, 6) and ``forces`` (N, L) are the
    estimates; ``truth_t`` (M,), ``X_PO_true`` (M, 4, 4) the truth, if known.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    X_0 = X_PO_true[0] if X_PO_true is not None else X_PO[0]
    position, rotation = displacements(X_PO, X_0)
    sigma = 3.0 * np.sqrt(np.maximum(np.diagonal(P_pose, axis1=1, axis2=2), 0.0))
    figure, (top, middle, bottom) = plt.subplots(3, 1, sharex=True, figsize=(8.0, 8.5))
    panels = ((top, position * 1e3, sigma[:, :3] * 1e3, "position displacement [mm]"),
              (middle, np.degrees(rotation), np.degrees(sigma[:, 3:]),
               "orientation displacement [deg]"))
    if X_PO_true is not None:
        true_position, true_rotation = displacements(X_PO_true, X_0)
        truths = (true_position * 1e3, np.degrees(true_rotation))
    for k, (axis, values, band, label) in enumerate(panels):
        for i, (name, colour) in enumerate(zip(AXES, COLOURS, strict=True)):
            axis.plot(t, values[:, i], color=colour, label=f"{name} estimate")
            axis.fill_between(t, values[:, i] - band[:, i], values[:, i] + band[:, i],
                              color=colour, alpha=0.15, linewidth=0)
            if X_PO_true is not None:
                axis.plot(truth_t, truths[k][:, i], color=colour, linestyle="--",
                          label=f"{name} truth")
        axis.set_ylabel(label)
        axis.grid(True, alpha=0.3)
    top.legend(ncol=3, fontsize=8, loc="best",
               title="shaded: estimate ± 3σ", title_fontsize=8)
    bottom.step(t, num_contacts, where="post", color="black", label="contacts")
    bottom.set_ylabel("contacts")
    bottom.set_xlabel("time [s]")
    bottom.grid(True, alpha=0.3)
    force_axis = bottom.twinx()
    touched = [j for j in range(forces.shape[1]) if np.any(forces[:, j] > 0)]
    for j in touched:
        force_axis.plot(t, forces[:, j], linewidth=1.0, label=link_names[j])
    force_axis.set_ylabel("normal force [N]")
    lines = bottom.get_legend_handles_labels()
    more = force_axis.get_legend_handles_labels()
    bottom.legend(lines[0] + more[0], lines[1] + more[1], fontsize=7, ncol=3, loc="upper left")
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    path = Path(path)
    try:
        with atomic_output(path, suffix=".png") as temporary:
            figure.savefig(temporary, dpi=110, format="png")
    finally:
        plt.close(figure)
    return path
