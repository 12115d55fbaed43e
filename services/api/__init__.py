"""REST API v1 of mocaplabel (FastAPI). ``create_app`` builds it; see ``services.api.main``."""

from .main import create_app

__all__ = ["create_app"]
