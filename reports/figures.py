"""A matplotlib figure as the base64 PNG every report embeds (drawn off-screen, on the Agg backend)."""

from __future__ import annotations

import base64
import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def png(fig) -> str:
    """The figure as a base64 PNG, closed once drawn."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()
