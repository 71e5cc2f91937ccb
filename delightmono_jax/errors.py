"""The exception a user's mistake raises: ``delightmono`` prints it as one line and exits 2 (cli.py)."""


class UserError(ValueError):
  """Bad input, a bad config or a file that cannot be used; the message names it and what is expected."""


class TrainingFailed(RuntimeError):
  """A run that cannot end as a success (non-finite steps); the message says what was saved and what to change."""


def first_line(error: BaseException) -> str:
  """``Type: the first line of the message`` of a library's error, which may be pages long (orbax's)."""
  return f"{type(error).__name__}: {(str(error).strip().splitlines() or [''])[0][:300]}"
