"""Array files read from several loader threads: numpy's header parsing never runs in two threads at once."""
import ast
import threading
import time

import numpy as np

from delightmono_jax.data import image_io


def test_array_headers_are_parsed_one_thread_at_a_time(tmp_path, monkeypatch):
  # CPython 3.11 < 3.11.8 can raise "AST constructor recursion depth mismatch" when threads parse concurrently
  np.save(tmp_path / "a.npy", np.arange(6.0))
  np.savez(tmp_path / "b.npz", x=np.ones(3), y=np.zeros(2))
  literal_eval, active, peak, lock = ast.literal_eval, [0], [0], threading.Lock()

  def watched(text):
    with lock:
      active[0] += 1
      peak[0] = max(peak[0], active[0])
    time.sleep(0.002)
    try:
      return literal_eval(text)
    finally:
      with lock:
        active[0] -= 1

  monkeypatch.setattr(ast, "literal_eval", watched)
  results = []

  def read():
    for _ in range(5):
      results.append(float(image_io.read_npy(str(tmp_path / "a.npy")).sum())
                     + float(image_io.read_npz(str(tmp_path / "b.npz"), ("x", "y"))["x"].sum()))
      results.append(float(image_io.read_npy(str(tmp_path / "a.npy"), mmap_mode="r")[2]))

  threads = [threading.Thread(target=read) for _ in range(6)]
  for t in threads:
    t.start()
  for t in threads:
    t.join()
  assert peak[0] == 1 and len(results) == 60 and results.count(18.0) == 30 and results.count(2.0) == 30
