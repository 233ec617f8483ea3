"""A node process ends promptly on SIGTERM with its status even when something in the
teardown or the interpreter's exit would hold it (node_main.TeardownGuard, end_process)."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import pytest

# A node process as the executables run it (node_main.run_node with exit_process), whose node
# can be made to hang in destroy_node or to leave a thread that never ends (standing in for a
# middleware thread that blocks the exit).
SCRIPT = textwrap.dedent('''
    import sys, threading, time
    from rclpy.node import Node
    from auv_msgs_util import node_main

    mode = sys.argv[1]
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

    node_main.run_node(Demo, 'exit_demo', [], exit_process=True)
    print('not reached', flush=True)
''')


def _run_and_stop(spawn, mode: str) -> tuple[int, str]:
    # A process still alive 30 s after SIGTERM is SIGKILLed: status -9.
    proc = spawn([sys.executable, '-c', SCRIPT, mode], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == 'spinning', proc.stderr_text()
    (code,) = spawn.stop(proc, sig=signal.SIGTERM, timeout_s=30.0)
    assert proc.stdout.read() == ''   # end_process: run_node never returned to the script
    return code, proc.stderr_text(None)


@pytest.mark.process
def test_a_teardown_hung_in_destroy_node_ends_with_the_status_and_the_stack(spawn):
    code, stderr = _run_and_stop(spawn, 'hang')
    assert code == 0, stderr
    warnings = [line for line in stderr.splitlines() if 'warning: teardown' in line]
    assert warnings == ['exit_demo: warning: teardown still running 1 s after the shutdown '
                        'began (hung in the middleware); exiting with status 0; the threads '
                        'were at:'], stderr
    # the stack names the call that hung
    assert 'in destroy_node' in stderr.split(warnings[0])[1], stderr
    assert 'shutting down: SIGTERM' in stderr


@pytest.mark.process
def test_a_thread_left_running_does_not_hold_the_exit(spawn):
    code, stderr = _run_and_stop(spawn, 'thread')
    assert code == 0, stderr
    assert 'warning: teardown' not in stderr and 'Traceback' not in stderr, stderr
