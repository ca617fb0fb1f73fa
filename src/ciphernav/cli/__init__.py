"""The Typer command line: thin, it parses flags into settings and calls the packages.

One module per group of commands (`*_commands.py`, each with a `register(app)`), the options
several commands share and their validation (`options`), and the console, log and progress bar
they print with (`output`). Nothing outside this package imports it; `main` is the entry point.
"""
