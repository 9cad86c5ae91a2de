"""The maprecog command line (installed as the ``maprecog_cli`` package)."""
