"""The one error type of bad user input."""

from __future__ import annotations

import os


class InputError(ValueError):
  """A user input that cannot be used, with a one-line reason.

  Attributes:
    source: the input (a path, or a name such as "points").
    problem: what is wrong, one line, ideally with the fix.
  """

  def __init__(self, source: str | os.PathLike, problem: str):
    self.source = os.fspath(source)
    self.problem = " ".join(str(problem).split())
    super().__init__(f"{self.source}: {self.problem}")
