"""Entry point of the `animkit` command.

Subcommands live in their own modules and are imported only when invoked (or listed), so that
`animkit info` does not pay for importing the renderer or USD.
"""

import importlib

import click

# command name → "module:attribute" of its click command.
COMMANDS = {
    "encode": "animkit_cli.codec:encode",
    "decode": "animkit_cli.codec:decode",
    "info": "animkit_cli.codec:info",
    "import": "animkit_cli.import_cmd:import_",
    "render": "animkit_cli.render:render",
    "bench": "animkit_cli.bench:bench",
    "demo": "animkit_cli.demo:demo",
}


class LazyGroup(click.Group):
    def list_commands(self, ctx):
        return list(COMMANDS)

    def get_command(self, ctx, name):
        target = COMMANDS.get(name)
        if target is None:
            return None
        module, attr = target.split(":")
        return getattr(importlib.import_module(module), attr)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="animkit")
def cli():
    """animkit: evaluate rigs, compress vertex caches, render previews."""


def main():
    cli(prog_name="animkit")


if __name__ == "__main__":
    main()
