"""Data folder shipped inside the installed package (see pyproject.toml)."""
