"""``benchmarks/peak_memory.py`` reads XLA's peak breakdown: the tree's depths, the bytes, and the groups."""
import pytest

from benchmarks.peak_memory import ARGUMENTS, grouped, peak_breakdown

# The layout of jaxlib 0.10.1's live-range file (lines taken from the DeLightMono step's, shortened).
LIVE_RANGE = """\
HloLiveRange (max 9467):
    wrapped_is-finite{}: 1 bytes (cumulative: 1103403731 bytes)
  Stack trace breakdown for peak usage: 1 000 bytes
    main.1471 (100.0%, total: 1 000 bytes, current: 0 bytes, remaining: 1 000 bytes)
      ├── state (30.0%, total: 300 bytes, current: 0 bytes, remaining: 1 000 bytes)
      │   ├── params (20.0%, total: 200 bytes, current: 0 bytes, remaining: 1 000 bytes)
      │   │   └── kernel (20.0%, total: 200 bytes, current: 200 bytes, remaining: 800 bytes)
      │   └── opt_state (10.0%, total: 100 bytes, current: 100 bytes, remaining: 700 bytes)
      ├── jit(train_step)/transpose(jvp(ReflectanceNet))/recon/jit(_pad)/pad (25.0%, total: 250 bytes, current: 250 \
bytes, remaining: 450 bytes)
      ├── jit(train_step)/jvp(ReflectanceNet)/conv0/conv/add (5.0%, total: 50 bytes, current: 50 bytes, remaining: \
400 bytes)
      ├── jit(train_step)/jvp(jit(take_along_axis))/gather (20.0%, total: 200 bytes, current: 200 bytes, remaining: \
200 bytes)
      ├── jit(train_step)/jvp(ViTDepthNet)/encoder/add (5.0%, total: 50 bytes, current: 50 bytes, remaining: 150 bytes)
      ├── jit(train_step)/jvp()/reduce_window_sum (10.0%, total: 100 bytes, current: 100 bytes, remaining: 50 bytes)
      ├── transpose_copy_fusion.1 (4.0%, total: 40 bytes, current: 40 bytes, remaining: 10 bytes)
      └── wrapped_is-finite (1.0%, total: 10 bytes, current: 10 bytes, remaining: 0 bytes)
  unrelated line after the breakdown (1.0%, total: 5 bytes, current: 5 bytes, remaining: 0 bytes)
"""


def test_the_breakdown_keeps_each_node_s_depth_and_bytes_and_stops_at_its_end():
  nodes = peak_breakdown(LIVE_RANGE)
  assert nodes[0] == (0, "main.1471", 1000)
  assert nodes[1:4] == [(1, "state", 300), (2, "params", 200), (3, "kernel", 200)]
  assert nodes[4] == (2, "opt_state", 100)
  assert nodes[-1] == (1, "wrapped_is-finite", 10)
  assert sum(size for depth, _, size in nodes if depth == 1) == 1000


def test_the_groups_split_the_peak_by_network_and_kind():
  groups = grouped(peak_breakdown(LIVE_RANGE))
  assert groups == {ARGUMENTS: 300, "ReflectanceNet": 300, "warps' bilinear gathers": 200,
                    "other operations (losses, light field, Adam)": 100, "ViTDepthNet": 50, "XLA layout copies": 40,
                    "other": 10}
  assert list(groups)[:2] == [ARGUMENTS, "ReflectanceNet"]   # largest first


def test_a_file_without_the_breakdown_is_refused():
  with pytest.raises(ValueError, match="Stack trace breakdown"):
    peak_breakdown("HloLiveRange (max 3):\n  InstructionSequence:\n")
