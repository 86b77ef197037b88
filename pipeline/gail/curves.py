"""Training-curve figure: D accuracy on expert/policy pairs, KL, surrogate gain, episode length, reach rate."""

from __future__ import annotations

import io

import numpy as np


def training_curves_png(history: list[dict], title: str = "") -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = np.array([r["iteration"] for r in history])

    def col(k):
        return np.array([r.get(k, np.nan) for r in history], dtype=float)

    fig, ax = plt.subplots(2, 3, figsize=(12, 6))
    ax[0, 0].plot(it, col("disc/acc_expert"), label="expert")
    ax[0, 0].plot(it, col("disc/acc_policy"), label="policy")
    ax[0, 0].axhline(0.5, color="grey", lw=0.5)
    ax[0, 0].set_title("discriminator accuracy")
    ax[0, 0].legend()
    for a, key, name in ((ax[0, 1], "policy/kl", "KL per TRPO step"), (ax[0, 2], "policy/surrogate_gain", "surrogate gain"),
                         (ax[1, 0], "episodes/mean_length", "episode length (points)"),
                         (ax[1, 1], "episodes/reached_fraction", "fraction reaching destination"),
                         (ax[1, 2], "time/samples_per_s", "samples / s")):
        a.plot(it, col(key))
        a.set_title(name)
    for a in ax.flat:
        a.set_xlabel("iteration")
    fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    return buf.getvalue()
