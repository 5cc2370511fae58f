"""Numba's on-disk cache shared by processes that compile at once (numerics/compiled.py)."""

import importlib
import pkgutil
import subprocess
import sys
import threading
import time
from contextlib import contextmanager

import numpy as np
from numba.core.dispatcher import Dispatcher

from numerics.compiled import LOCK_DIR, lock_name
from tests.conftest import python

PACKAGES = ("numerics", "physics", "scenarios", "twin", "hardware", "analysis")
# Holds lock files (argv[1:]) as compile_lock does until stdin closes; says "held" once it has them.
HOLDER = ("import fcntl, os, sys\n"
          "for path in sys.argv[1:]:\n"
          "    fcntl.flock(os.open(path, os.O_RDONLY | os.O_CREAT, 0o600), fcntl.LOCK_EX)\n"
          "print('held', flush=True); sys.stdin.read()\n")


@contextmanager
def locks_held_by_another_process(*dispatchers):
    LOCK_DIR.mkdir(mode=0o700, exist_ok=True)
    paths = [str(LOCK_DIR / lock_name(d)) for d in dispatchers]
    with subprocess.Popen([sys.executable, "-c", HOLDER, *paths],
                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) as holder:
        assert holder.stdout.readline() == "held\n"
        yield
        holder.stdin.close()  # the holder lets go


def test_every_compiled_function_of_the_project_compiles_under_its_lock():
    """A plain ``njit(cache=True)`` would bring numba's cross-process cache race back."""
    dispatchers = {}
    for package in PACKAGES:
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            module = importlib.import_module(info.name)
            for name, value in vars(module).items():
                if isinstance(value, Dispatcher) and value.__module__ == info.name:
                    dispatchers[f"{info.name}.{name}"] = value
    assert len(dispatchers) >= 30  # the kernels of steering, planning, physics and the rig
    unlocked = [name for name, d in dispatchers.items()
                if not getattr(d, "compiles_under_lock", False)]
    assert unlocked == []


def test_a_compilation_waits_while_another_process_compiles_that_function(tmp_path, monkeypatch):
    (tmp_path / "lock_probe.py").write_text(
        "from numerics.compiled import cached_njit\n\n"
        "@cached_njit()\n"
        "def doubled_sum(a):\n"
        "    return 2.0 * a.sum()\n\n"
        "@cached_njit()\n"
        "def halved_sum(a):\n"
        "    return 0.5 * a.sum()\n\n"
        "@cached_njit()\n"
        "def tripled_sum(a):\n"
        "    return 3.0 * a.sum()\n\n"
        "@cached_njit()\n"
        "def sextupled_sum(a):\n"
        "    return 2.0 * tripled_sum(a)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    probe = importlib.import_module("lock_probe")
    assert lock_name(probe.doubled_sum) != lock_name(probe.halved_sum)
    results = []
    caller = threading.Thread(target=lambda: results.append(probe.doubled_sum(np.ones(3))))
    importing = f"import sys; sys.path.insert(0, {str(tmp_path)!r})\nimport numpy as np\n"
    # a caller's compile waits for its callee's lock too (it compiles its callee inside;
    # another process, since this one's waiting compile holds its thread lock)
    outer = subprocess.Popen([sys.executable, "-c", importing + "from lock_probe import sextupled_sum\n"
                              "print('ready', flush=True); sys.stdin.readline()\n"
                              "print(sextupled_sum(np.ones(3)))\n"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert outer.stdout.readline() == "ready\n"
        with locks_held_by_another_process(probe.doubled_sum, probe.tripled_sum):
            caller.start()
            outer.stdin.write("call\n")
            outer.stdin.flush()
            # another function compiles meanwhile, in a process of its own
            other = python(importing + "from lock_probe import halved_sum\n"
                           "print(halved_sum(np.ones(4)))\n", timeout=60)
            assert other.returncode == 0 and other.stdout.split() == ["2.0"], other.stderr
            time.sleep(1.0)  # compiling and saving one of these takes well under that
            assert caller.is_alive() and outer.poll() is None
            assert not list(tmp_path.glob("__pycache__/*doubled_sum*.nbi"))
            assert not list(tmp_path.glob("__pycache__/*tripled_sum*.nbi"))
        caller.join(timeout=120)
        assert results == [6.0]
        answer, _ = outer.communicate(timeout=120)
        assert outer.returncode == 0 and answer.split() == ["18.0"]
    finally:
        outer.kill()
        outer.wait()
    assert list(tmp_path.glob("__pycache__/lock_probe.doubled_sum-*.nbi"))  # saved once free
    assert (LOCK_DIR / lock_name(probe.doubled_sum)).exists()
    # warm calls do not take the lock: they answer while another process holds it
    with locks_held_by_another_process(probe.doubled_sum):
        assert probe.doubled_sum(np.ones(4)) == 8.0


def test_a_fork_server_loads_the_cached_kernels_once_for_every_run_it_forks():
    """What twin.fork_server_preload does: the overloads in numba's cache, loaded without a
    call (a forked run then finds them in memory)."""
    call = "import numpy as np; from numerics.pairwise import pairwise_sum; pairwise_sum(np.ones(9))"
    assert python(call).returncode == 0  # now in the cache
    probe = ("from numerics.pairwise import pairwise_sum\n"
             "from numerics.compiled import load_cached_overloads\n"
             "before = len(pairwise_sum.overloads)\n"
             "loaded = load_cached_overloads()\n"
             "print(before, loaded, len(pairwise_sum.overloads))\n")
    result = python(probe)
    assert result.returncode == 0, result.stderr
    before, loaded, after = map(int, result.stdout.split())
    assert before == 0 and loaded >= 1 and after >= 1


def test_a_fork_server_loads_before_each_fork_what_the_cache_gained_since_it_started(tmp_path):
    """A fork server started on a cold cache: a kernel that another process compiled later is
    in every child forked after that, loaded once in the server; while another process holds
    its lock, a fork does not wait for it."""
    (tmp_path / "refresh_probe.py").write_text(
        "from numerics.compiled import cached_njit\n\n"
        "@cached_njit()\n"
        "def summed(a):\n"
        "    return a.sum()\n")
    server = (f"import os, subprocess, sys\nsys.path.insert(0, {str(tmp_path)!r})\n"
              "import numpy as np\n"
              "from numerics.compiled import LOCK_DIR, lock_name, load_cached_overloads, "
              "load_cached_overloads_before_each_fork\n"
              "from refresh_probe import summed\n"
              "load_cached_overloads()\n"
              "load_cached_overloads_before_each_fork()\n"
              "def fork():\n"
              "    pid = os.fork()\n"
              "    if pid == 0:\n"
              "        os._exit(10 + len(summed.overloads))\n"
              "    return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) - 10\n"
              "counts = [len(summed.overloads), fork()]\n"
              "subprocess.run([sys.executable, '-c', 'import sys; sys.path.insert(0, sys.argv[1]); "
              "import numpy as np; from refresh_probe import summed; summed(np.ones(2))', "
              "sys.argv[1]], check=True)\n"
              "holder = subprocess.Popen([sys.executable, '-c', sys.argv[2], "
              "str(LOCK_DIR / lock_name(summed))], stdin=subprocess.PIPE, "
              "stdout=subprocess.PIPE, text=True)\n"
              "assert holder.stdout.readline() == 'held\\n'\n"
              "counts.append(fork())  # compiled elsewhere meanwhile: not waited for\n"
              "holder.stdin.close(); holder.wait()\n"
              "counts += [fork(), fork(), len(summed.overloads)]\n"
              "print(*counts)\n")
    result = python(server, str(tmp_path), HOLDER, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["0", "0", "0", "1", "1", "1"]


def test_without_a_lock_file_compiling_goes_on_and_says_so_once(tmp_path):
    (tmp_path / "lock_probe_unlocked.py").write_text(
        "from numerics.compiled import cached_njit\n\n"
        "@cached_njit()\n"
        "def tripled_sum(a):\n"
        "    return 3.0 * a.sum()\n")
    probe = ("import pathlib, sys\nimport numpy as np\nimport numerics.compiled as compiled\n"
             f"compiled.LOCK_DIR = pathlib.Path({str(tmp_path / 'missing' / 'x.locks')!r})\n"
             f"sys.path.insert(0, {str(tmp_path)!r})\n"
             "from lock_probe_unlocked import tripled_sum\n"
             "print(tripled_sum(np.ones(3)), tripled_sum(np.ones(3, np.int64)))\n")
    result = python(probe)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["9.0", "9.0"]
    assert result.stderr.count("oemtwin: cannot open the compile lock") == 1


def test_a_cache_entry_that_does_not_load_leaves_the_fork_server_s_head_start_to_the_run(tmp_path):
    """A truncated index must not stop the fork server's preload (the run would report it)."""
    (tmp_path / "lock_probe_broken.py").write_text(
        "from numerics.compiled import cached_njit\n\n"
        "@cached_njit()\n"
        "def halved_sum(a):\n"
        "    return 0.5 * a.sum()\n")
    setup = f"import sys; sys.path.insert(0, {str(tmp_path)!r})\nimport numpy as np\n"
    assert python(setup + "from lock_probe_broken import halved_sum; halved_sum(np.ones(2))"
                  ).returncode == 0
    (index,) = tmp_path.glob("__pycache__/lock_probe_broken.halved_sum-*.nbi")
    index.write_bytes(index.read_bytes()[:3])
    result = python(setup + "import lock_probe_broken\n"
                    "from numerics.compiled import load_cached_overloads\n"
                    "print(load_cached_overloads() >= 0)\n")
    assert result.returncode == 0 and result.stdout.split() == ["True"], result.stderr
