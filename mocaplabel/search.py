"""Tree search for every labelling a strong classifier accepts (thesis §4.4.2); kernels in ``kernels``."""

from .kernels import TRUNCATED_NODES, TRUNCATED_SOLUTIONS, search, search_many, strong_accepts

__all__ = ["TRUNCATED_NODES", "TRUNCATED_SOLUTIONS", "search", "search_many", "strong_accepts"]
