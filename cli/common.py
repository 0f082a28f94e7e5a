"""What every subcommand shares: turning user errors into one line and exit status 2, progress
bars that switch themselves off when stderr is not a terminal, and argument parsers."""

import functools
import sys

import click

from animkit.errors import AnimkitError


class UserError(click.ClickException):
    """A user's mistake: printed as one line on stderr, exit status 2, no traceback."""

    exit_code = 2

    def show(self, file=None):
        click.echo(f"animkit: error: {self.format_message()}", err=True)


def reports_errors(fn):
    """Decorator for a command body: AnimkitError (and OSError on user paths) → UserError."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except AnimkitError as exc:
            raise UserError(str(exc)) from None
        except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
            raise UserError(f"{exc.strerror}: {exc.filename}") from None

    return wrapper


def progress_wanted(quiet):
    return not quiet and sys.stderr.isatty()


def progressbar(length, label, *, quiet=False):
    """A click progress bar on stderr, or a no-op stand-in when quiet or not a TTY."""
    if not progress_wanted(quiet):
        return _NoProgress()
    return click.progressbar(length=length, label=label, file=sys.stderr)


class _NoProgress:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n, current_item=None):
        pass


def parse_frames(text):
    """'A:B' (Python slice, either end optional, B exclusive) or 'N' → slice; None → None."""
    if text is None:
        return None
    try:
        if ":" in text:
            parts = text.split(":")
            if len(parts) > 3:
                raise ValueError
            values = [int(p) if p.strip() else None for p in parts]
            return slice(*values)
        n = int(text)
        return slice(n, n + 1)
    except ValueError:
        raise UserError(f"--frames: expected A:B or N with integers, got {text!r}") from None


def parse_size(text):
    """'WxH' → (W, H)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if w <= 0 or h <= 0 or w > 16384 or h > 16384:
            raise ValueError
        return w, h
    except ValueError:
        raise UserError(f"--size: expected WxH with 1..16384 pixels each, got {text!r}") from None
