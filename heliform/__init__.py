"""heliform command-line front end (``heliform <command> ...``)."""
