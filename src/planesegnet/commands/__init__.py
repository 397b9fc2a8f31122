"""One module per ``planeseg`` sub-command (see planesegnet/cli.py for the protocol)."""
