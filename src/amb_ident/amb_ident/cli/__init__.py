"""Command-line tools; the library never parses argv or prints."""
