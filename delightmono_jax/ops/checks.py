"""Trace-time shape checks shared by the ops: errors name the argument, the shape received and the one expected."""


def check_shape(name: str, x, expected: str, rank: int | None = None, last: int | None = None) -> None:
  """Raises ValueError unless ``x`` has ``rank`` dims and (if given) last dim ``last``.

  ``expected`` is the human-readable form of the expected shape, e.g. ``"[B, H, W, 1]"``.
  """
  shape = tuple(getattr(x, "shape", ()))
  if (rank is not None and len(shape) != rank) or (last is not None and (not shape or shape[-1] != last)):
    raise ValueError(f"{name}: got shape {shape}, expected {expected}")


def check_float(name: str, x) -> None:
  dtype = getattr(x, "dtype", None)
  if dtype is None or dtype.kind != "f":
    raise ValueError(f"{name}: got dtype {dtype}, expected a floating-point array")


def check_same_hw(name_a: str, a, name_b: str, b) -> None:
  if a.shape[:3] != b.shape[:3]:
    raise ValueError(f"{name_a} has shape {tuple(a.shape)} but {name_b} has shape {tuple(b.shape)}: "
                     f"batch, height and width must match")
