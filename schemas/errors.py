"""The errors a user can cause, for every package (stages, hoi, the engine). The CLI prints a
`GrasplineError`'s message alone, on one line; any other exception is a bug and shows its traceback.

The subclasses that name bad input also derive from `ValueError`, which is what they are.
"""
from __future__ import annotations


class GrasplineError(Exception):
    """Something the person running graspline can fix: the message says what and where."""


class ProfileError(GrasplineError, ValueError):
    """A bad profile file, profile name, or param value (from the profile or from `--param`)."""


class DatasetError(GrasplineError, ValueError):
    """An input dataset's file, record or field is not what its format says."""


class VerdictError(GrasplineError, ValueError):
    """An annotator's verdict file is malformed."""


class SchemaError(GrasplineError):
    """A stage's staged artifact does not hold what its declared outputs say."""


class StageFailed(GrasplineError):
    """A stage failed. `traceback` holds the stage's traceback when the cause was not a
    `GrasplineError` (a bug, which the CLI shows whole); it is always in the stage's stage.log."""

    def __init__(self, message: str, traceback: str | None = None):
        super().__init__(message)
        self.traceback = traceback


class UsageError(GrasplineError, ValueError):
    """A command's argument asks for what is not there: an unknown benchmark, a round without a sheet,
    a verdict file that only `--overwrite` may replace."""


class MissingArtifact(GrasplineError):
    """The store holds no artifact of a stage for the profile: the message says which, and to run it."""

    def __init__(self, store, stage: str, profile: str):
        super().__init__(f"{store}: no {stage} artifact for profile {profile!r}; "
                         f"run `graspline run {stage} --profile {profile}` first")
