"""Review mode: a saved project read-only, browsed and re-solved beside it (see
:mod:`app.review.window`)."""

from app.review.common import BANNER
from app.review.window import ReviewWindow

__all__ = ["BANNER", "ReviewWindow"]
