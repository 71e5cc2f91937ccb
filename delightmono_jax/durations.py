"""Remaining times as the progress lines print them."""
import math


def eta_text(seconds: float) -> str:
  """``HH:MM:SS`` (hours past 99 kept whole), or ``--:--:--`` while the rate is unknown."""
  if not math.isfinite(seconds) or seconds < 0:
    return "--:--:--"
  minutes, secs = divmod(int(round(seconds)), 60)
  hours, minutes = divmod(minutes, 60)
  return f"{hours:02d}:{minutes:02d}:{secs:02d}"
