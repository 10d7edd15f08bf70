"""Commands: users_cmd."""
from .app import main  # noqa: F401
