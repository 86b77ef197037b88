"""Training-curve figure: D accuracy on expert/policy pairs, KL, surrogate gain, episode length, reach rate, and
with a stopping rule the held-out score it watched (``pipeline.gail.stopping``)."""

from __future__ import annotations

import io

import numpy as np


def training_curves_png(history: list[dict], title: str = "", held_out: list[dict] | None = None) -> bytes:
    """``held_out``: the stopping rule's curve (``Stopper.summary()["curve"]``: step, dtw_mean_m, rmse_3d_m,
    reached_fraction, best), drawn in a last column with the kept policy marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = np.array([r["iteration"] for r in history])

    def col(k):
        return np.array([r.get(k, np.nan) for r in history], dtype=float)

    cols = 4 if held_out else 3
    fig, ax = plt.subplots(2, cols, figsize=(4 * cols, 6))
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
    if held_out:
        steps = np.array([r["step"] for r in held_out])
        score = np.array([r["dtw_mean_m"] for r in held_out]) / 1000.0
        rmse = np.array([r["rmse_3d_m"] for r in held_out]) / 1000.0
        kept = max((r for r in held_out if r["best"]), key=lambda r: r["step"], default=None)
        ax[0, 3].plot(steps, score, marker=".", label="DTW path mean (the rule's score)")
        ax[0, 3].plot(steps, rmse, marker=".", lw=0.8, label="3-D RMSE")
        if kept is not None:
            ax[0, 3].plot([kept["step"]], [kept["dtw_mean_m"] / 1000.0], "r*", ms=12, label="kept")
        ax[0, 3].legend(fontsize=7)
        ax[0, 3].set_title("held-out error (km)")
        ax[1, 3].plot(steps, [r["reached_fraction"] for r in held_out], marker=".")
        ax[1, 3].set_title("held-out: fraction reaching")
    for a in ax.flat:
        a.set_xlabel("iteration")
    fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    return buf.getvalue()
