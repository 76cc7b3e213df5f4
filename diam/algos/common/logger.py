"""SB3's default logger without its folder.

Without a TensorBoard folder SB3's ``configure`` still makes an empty ``tempdir/SB3-<time>``
folder on every ``learn`` (one per bench train job, one per test); this logger has none and
prints SB3's table to stdout when ``verbose``.
"""

from __future__ import annotations

import sys


def folderless_logger(verbose: int):
    from stable_baselines3.common.logger import HumanOutputFormat, Logger

    return Logger(folder=None, output_formats=[HumanOutputFormat(sys.stdout)] if verbose >= 1 else [])
