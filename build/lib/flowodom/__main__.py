"""`python -m flowodom` is the `flowodom` command."""

from .cli import entry

entry()
