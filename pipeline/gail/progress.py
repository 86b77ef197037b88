"""A terminal progress bar drawn from the trainer's ``on_progress`` rows (command-line use only).

The training loop reports progress only through its callback; a command line that wants a bar passes
``ProgressBar(total)`` (or ``train_gail(..., progress_bar=True)``, which does that) and the library loop never
touches the terminal.
"""

from __future__ import annotations

from collections.abc import Callable


class ProgressBar:
    """``on_progress`` callback that moves a tqdm bar to each row's ``iteration`` and shows key metrics;
    ``then`` (optional) receives every row as well."""

    def __init__(self, total: int, initial: int = 0, then: Callable[[dict], None] | None = None, desc: str = "GAIL"):
        from tqdm.auto import tqdm

        self._bar = tqdm(total=total, initial=initial, desc=desc, unit="it")
        self._then = then

    def __call__(self, row: dict) -> None:
        self._bar.update(int(row["iteration"]) - self._bar.n)
        self._bar.set_postfix(acc_e=f"{row['disc/acc_expert']:.2f}", acc_p=f"{row['disc/acc_policy']:.2f}",
                              reach=f"{row['episodes/reached_fraction']:.2f}", sps=f"{row['time/samples_per_s']:.0f}")
        if row["iteration"] >= self._bar.total:
            self._bar.close()
        if self._then is not None:
            self._then(row)
