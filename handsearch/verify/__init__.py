"""A learned verifier of full-pose hypotheses (issue 17; Krull et al., 2015).

:class:`Verifier` scores hypotheses rendered into a frame's crop against the observed
crop (lower: nearer the truth); HSO picks with it (``select="verifier"``). Above the
search layer, :mod:`handsearch.verify.hypotheses` gathers HSO's chains on labelled
frames and :mod:`handsearch.verify.training` fits a verifier to them (``handsearch
train verifier``); this package's top imports only the scorer, so HSO can import it.
"""

from handsearch.verify.verifier import (
    Verifier,
    VerifierNet,
    load_verifier,
    rank_sum_pick,
    render_hypotheses,
)

__all__ = ["Verifier", "VerifierNet", "load_verifier", "rank_sum_pick", "render_hypotheses"]
