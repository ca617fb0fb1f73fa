"""The Typer command line: thin, it parses flags and calls the packages."""
