"""Figure helpers of the composition layer: PNGs written atomically.

Every figure of the composition layer (comparisons, validation, signatures, rheology,
sweeps) is written by :func:`save_figure_atomic`, which also makes its labels independent
of the working directory: matplotlib's default DejaVu mathtext fonts have no calligraphic
face, and for ``\\mathcal`` it looks the font name ``cal`` up as a file name, so a file or
folder named ``cal`` in the working directory (a calibration folder) broke every figure
with an 𝓡 label. The layer's figures are drawn with the STIX sans fonts, which have
the face: set once, when this module is imported (every figure module of the layer
imports it, or :func:`pyplot`, before it draws), and checked again on each figure when
it is saved (:func:`calligraphic_labels`, for a text made before).
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from runs.stages import publish

#: mathtext font sets without a calligraphic face (matplotlib's DejaVu sets)
NO_CAL = ("dejavusans", "dejavuserif")
#: the font set that draws ``\mathcal`` instead (sans, close to DejaVu Sans)
CAL_FONTSET = "stixsans"


def use_calligraphic_fonts():
    """Make matplotlib's default mathtext font set one that has ``\\mathcal`` (module doc).

    A font set chosen by the user (``cm``, ``stix``, ``custom``) is kept.
    """
    import matplotlib

    if matplotlib.rcParams["mathtext.fontset"] in NO_CAL:
        matplotlib.rcParams["mathtext.fontset"] = CAL_FONTSET


def pyplot():
    """matplotlib's pyplot on the non-interactive Agg backend, with :func:`use_calligraphic_fonts`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    use_calligraphic_fonts()
    return plt


def calligraphic_labels(fig):
    """Give every text of ``fig`` that uses ``\\mathcal`` a font set with that face.

    Returns the number of texts changed. A text made with another font set
    (``cm``, ``stix``, ``custom``) is left as it is.
    """
    from matplotlib.text import Text

    changed = 0
    for text in fig.findobj(Text):
        if r"\mathcal" in text.get_text() and text.get_math_fontfamily() in NO_CAL:
            text.set_math_fontfamily(CAL_FONTSET)
            changed += 1
    return changed


def save_figure_atomic(fig, path, dpi=120):
    """Save a matplotlib figure to ``path`` through a temporary file and a rename
    (its ``\\mathcal`` labels first given a font set that has them: the module's doc)."""
    path = Path(path)
    calligraphic_labels(fig)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi)
        publish(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


use_calligraphic_fonts()
