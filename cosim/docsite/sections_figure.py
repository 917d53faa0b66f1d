"""The figure of the uniform-curvature rule on the documentation's "Arms of several sections".

One panel per section count (1, 2, 3 default sections): the arm's backbone at three tips of
the scaled task (the paper's start, a point of its circle and a point bent further, each
times sum L0 / 0.15 m), every section its own colour, the joints marked, in the bending
plane's side view. Under the rule each pose is one constant-curvature arc, the sections'
shares of it.
"""

from __future__ import annotations

import io

import numpy as np

from softarm import kernels
from softarm.kinematics import inverse_kinematics_sections
from softarm.sections import ChainDynamics, SectionedArm

COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red")


#: the tips drawn (m, for one section; scaled by the arm's length): the paper's start, a
#: point of its circle, one bent further
TIPS = ((-0.0990, -0.0017, 0.1067), (0.1, 0.0, 0.147), (0.12, 0.0, 0.06))


def uniform_curvature_png(sections=(1, 2, 3), tips=TIPS) -> bytes:
    """The PNG (bytes) of the figure (module doc)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    module = kernels.load_or_plain()[0]
    xi = np.linspace(0.0, 1.0, 25)
    fig, axes = plt.subplots(1, len(sections), figsize=(4 * len(sections), 4.2))
    for ax, n in zip(np.atleast_1d(axes), sections):
        arm = SectionedArm.uniform(n)
        dyn = ChainDynamics(arm, module)
        scale = arm.task_scale
        for j, one_section_tip in enumerate(tips):
            tip = scale * np.asarray(one_section_tip)
            q = inverse_kinematics_sections(tip, np.zeros(3), np.zeros(3),
                                            arm.per_section("L0"), arm.per_section("r"))[0]
            positions, _ = dyn.backbone(q, xi)
            # the bending plane: the horizontal direction of the tip
            direction = tip[:2] / max(np.linalg.norm(tip[:2]), 1e-12)
            shade = 0.35 + 0.65 * (j + 1) / len(tips)
            for k in range(n):
                along = positions[k, :, :2] @ direction
                ax.plot(1e3 * along, 1e3 * positions[k, :, 2], color=COLOURS[k % 4],
                        lw=3, alpha=shade, label=f"section {k + 1}" if j == 0 else None)
                ax.plot(1e3 * along[-1], 1e3 * positions[k, -1, 2], "o", ms=4, color="k",
                        alpha=shade)
        ax.set_title(f"{n} section{'s' if n > 1 else ''} (task x {scale:g})")
        ax.set_xlabel("along the bending plane (mm)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    np.atleast_1d(axes)[0].set_ylabel("z (mm)")
    fig.suptitle("The uniform-curvature rule: each pose one arc, each section its share")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    return buffer.getvalue()


__all__ = ["uniform_curvature_png"]
