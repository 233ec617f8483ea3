"""A node process ends promptly on SIGTERM even when something in its teardown or in the
interpreter's exit would hold it (node_main.arm_exit_watchdog): status 1, the watchdog's
timeout line and the stacks."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import pytest

from process_helpers import WATCHDOG_LINE, exit_ok

# A node process as the executables run it (node_main.run_node with bound_exit), whose node
# can be made to hang in destroy_node or to leave a thread that never ends (standing in for a
# middleware thread that blocks the exit).
SCRIPT = textwrap.dedent('''
    import sys, threading, time
    from rclpy.node import Node
    from auv_msgs_util import node_main

    mode = sys.argv[1]
    if mode != 'clean':   # a clean stop keeps the 5 s of the executables
        node_main.TEARDOWN_TIMEOUT_S = 1.0

    class Demo(Node):
        def __init__(self):
            super().__init__('exit_demo')
            if mode == 'thread':
                threading.Thread(target=time.sleep, args=(3600,), daemon=False).start()
            print('spinning', flush=True)

        def destroy_node(self):
            super().destroy_node()
            if mode == 'hang':
                time.sleep(3600)

    node_main.run_node(Demo, 'exit_demo', [], bound_exit=True)
''')


def _run_and_stop(spawn, mode: str) -> tuple[int, str]:
    # A process still alive 30 s after SIGTERM is SIGKILLed: status -9.
    proc = spawn([sys.executable, '-c', SCRIPT, mode], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == 'spinning', proc.stderr_text()
    (code,) = spawn.stop(proc, sig=signal.SIGTERM, timeout_s=30.0)
    return code, proc.stderr_text(None)


@pytest.mark.process
def test_a_teardown_hung_in_destroy_node_ends_with_the_watchdog_and_the_stack(spawn):
    code, stderr = _run_and_stop(spawn, 'hang')
    assert code == 1, stderr
    assert WATCHDOG_LINE.search(stderr), stderr
    after = stderr[WATCHDOG_LINE.search(stderr).end():]
    assert 'in destroy_node' in after and 'in run_node' in after, stderr   # the call that hung
    assert 'shutting down: SIGTERM' in stderr
    with pytest.warns(UserWarning, match='ended by its exit watchdog'):
        assert exit_ok(1, stderr)
    assert not exit_ok(2, stderr) and not exit_ok(1, 'Timeout') and exit_ok(0, '')


@pytest.mark.process
def test_a_thread_left_running_does_not_hold_the_exit(spawn):
    # the interpreter's exit joins every non-daemon thread: the watchdog is armed past run_node
    code, stderr = _run_and_stop(spawn, 'thread')
    assert code == 1, stderr
    assert WATCHDOG_LINE.search(stderr) and 'in _shutdown' in stderr, stderr


@pytest.mark.process
def test_a_clean_stop_is_status_0_without_the_watchdog(spawn):
    code, stderr = _run_and_stop(spawn, 'clean')
    assert code == 0 and not WATCHDOG_LINE.search(stderr), stderr
