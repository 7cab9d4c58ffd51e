"""Sub-commands of the ``georay`` CLI, one module each (see :mod:`georay.cli`)."""
