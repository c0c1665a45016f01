"""softac's version, in a module of its own so that what reports it (the command's ``--version``, a report's
machine facts) need not import the package's ``__init__``, which imports the command."""

__version__ = "0.1.0"
