"""The ``adhesion`` command and the commands that are not services (evaluate, report, up)."""
