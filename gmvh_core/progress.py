"""Whether a progress bar is hidden: by its own rule, or by TQDM_DISABLE for every bar.

gmvh's bars pass `disable=` (a short loop shows none), and tqdm lets an explicit argument win
over its `TQDM_DISABLE` environment variable, so that a notebook or a script's log could not
turn them off. `hidden(rule)` is what each of them passes.
"""

from __future__ import annotations

import os

ON = ("1", "true", "yes", "on")


def hidden(rule: bool = False) -> bool:
    """`rule`, or True when TQDM_DISABLE is 1, true, yes or on (any case)."""
    return bool(rule) or os.environ.get("TQDM_DISABLE", "").strip().lower() in ON
