"""The command line ``cavplan``: one module per command (``plan``, ``simulate``, ``campaign``,
``bench``, …), registered on the app in :mod:`cavplan.cli.commands`; shared argument checks and
the one usage-error type in :mod:`cavplan.cli.util`.

Adding a command: define it in its own module and register it in :mod:`cavplan.cli.commands`::

    from cavplan.cli.mycommand import mycommand
    app.command()(mycommand)
"""

from cavplan.cli.commands import app, main

__all__ = ["app", "main"]
