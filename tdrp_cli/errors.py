"""Typed errors of the library. The CLI turns every `TdrpError` into one line and exit code 2."""

from __future__ import annotations

ERROR_PREFIX = "tdrp: error: "  # the one line a failed command prints on stderr begins so


class TdrpError(Exception):
    """Base of every error a user can cause with bad input; never a bug in tdrp itself."""


class EnvSpecError(TdrpError):
    """An env spec string that names no known environment or carries a bad option."""


class OptionError(TdrpError):
    """A command-line option whose value cannot work (e.g. `--episodes 0`)."""


class DatasetError(TdrpError):
    """A file that is not a readable tdrp dataset."""


class TruncatedDatasetError(DatasetError):
    """A dataset file that ends before its footer: a recorder died or is still writing."""


class PolicyError(TdrpError):
    """A policy that cannot be loaded or does not fit the environment."""


class ModelFileError(TdrpError):
    """An encoder, goals or reward-model file that cannot be read or is of another kind."""


class NonFiniteDataError(DatasetError):
    """A dataset whose observations, actions, rewards or final states hold NaN or inf."""


class OutputError(TdrpError):
    """An output that could not be written (a full disk, a file size limit, no permission); what
    was there before is left as it was."""


class TrainingError(TdrpError):
    """A fit that cannot give a usable result: a loss or weights that became NaN or inf."""


class TdrpWarning(UserWarning):
    """Something the user should know that does not stop the command (a file given twice, episodes
    dropped); the CLI prints each as one `tdrp: warning:` line on stderr."""
