"""`softac keys | head`: a reader that leaves early ends the listing quietly, without a BrokenPipeError."""

import subprocess
import sys


def test_a_closed_stdout_exits_quietly():
    # A reader gone before the first write always breaks the pipe; with `head -1` the whole listing may fit in
    # the pipe's buffer before head exits, and then nothing breaks.
    gone = subprocess.Popen([sys.executable, "-m", "softac.cli", "keys"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    gone.stdout.close()
    _, err = gone.communicate(timeout=60)
    assert err.decode() == "" and gone.returncode == 141  # 128 + SIGPIPE, as a shell reports a writer cut off

    head = subprocess.run(f"'{sys.executable}' -m softac.cli presets | head -1", shell=True, capture_output=True,
                          text=True, timeout=60)
    assert head.stderr == "" and head.stdout.count("\n") == 1
