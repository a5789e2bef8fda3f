from IPython.core.interactiveshell import InteractiveShell

from vatutor import memory


def test_trim_hook_registers_once_and_runs_after_each_cell(monkeypatch):
    calls = []
    monkeypatch.setattr(memory, "_malloc_trim", lambda: calls.append(1))
    shell = InteractiveShell.instance()
    assert memory.trim_after_each_cell(shell)
    assert memory.trim_after_each_cell(shell)                      # a second call adds nothing
    hooks = [f for f in shell.events.callbacks["post_run_cell"] if f is memory._after_cell]
    assert len(hooks) == 1
    shell.run_cell("x = bytearray(50_000_000); del x")
    shell.run_cell("y = 1")
    assert len(calls) == 2                                         # once after each cell
    memory.release_memory()
    assert len(calls) == 3


def test_no_shell_no_hook():
    class NoEvents:
        pass
    assert memory.trim_after_each_cell(NoEvents()) is False


def test_reuse_freed_blocks_sets_glibc_thresholds_once(monkeypatch):
    calls = []

    class FakeLibc:
        def mallopt(self, param, value):
            calls.append((param, value))
            return 1

    monkeypatch.setattr(memory, "_REUSING", False)
    monkeypatch.setattr(memory, "_libc", lambda: FakeLibc())
    assert memory.reuse_freed_blocks() and memory.reuse_freed_blocks()
    assert calls == [(-3, memory.MMAP_THRESHOLD), (-1, memory.TRIM_THRESHOLD)]   # once, not twice
    monkeypatch.setattr(memory, "_REUSING", False)
    monkeypatch.setattr(memory, "_libc", lambda: None)                           # no glibc
    assert memory.reuse_freed_blocks() is False
