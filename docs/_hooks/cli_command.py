"""The ``rimless`` typer app as a click command, for the site's generated CLI reference."""

import typer

from rimless.cli import app

command = typer.main.get_command(app)
