"""Entry points above the core: the command line."""
