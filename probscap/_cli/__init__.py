"""Sub-commands of the ``probscap`` command, one module each (see :mod:`probscap.cli`)."""
