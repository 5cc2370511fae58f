"""A task whose unpickling, in the run's own process, notes that process's pid in a file and
then sleeps: a run under way for as long as a test needs (imported by name in the runs'
processes, so it lives in a module, not in a test)."""

import os
import time
from pathlib import Path


def note_pid_and_sleep(path: str) -> None:
    Path(path).write_text(str(os.getpid()))
    time.sleep(120)


class NotesItsPidAndSleeps:
    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return note_pid_and_sleep, (self.path,)
