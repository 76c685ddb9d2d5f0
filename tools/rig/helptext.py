"""The `--help` of the stewart commands: each option with its default, except where it has none
(None, or a flag's False: "(default: None)" tells a reader nothing)."""

import argparse


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    def _get_help_string(self, action):
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)


class RawDefaultsHelpFormatter(argparse.RawDescriptionHelpFormatter, DefaultsHelpFormatter):
    """The same, with the description and epilog as written (line breaks kept)."""
