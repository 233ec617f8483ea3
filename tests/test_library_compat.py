"""The compat modules over the libraries' private names (``auv_msgs_util.rclpy_compat`` and
``auv_msgs_util.mcap_compat``): each function against the installed library, the version
they were checked on, and a scan of ``src/`` for private names used anywhere else."""

from __future__ import annotations

import ast
import importlib.metadata
import inspect
import time
from io import BytesIO
from pathlib import Path
from typing import Any, Iterator

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from auv_msgs_util import mcap_compat, rclpy_compat
from auv_msgs_util.mcap_compat import (finalize_chunk, record_buffer, writer_chunk_builder,
                                       writer_chunk_size, writer_statistics)

SRC = Path(__file__).resolve().parents[1] / 'src'
COMPAT = {'rclpy': SRC / 'auv_msgs_util/auv_msgs_util/rclpy_compat.py',
          'mcap': SRC / 'auv_msgs_util/auv_msgs_util/mcap_compat.py'}

#: the private names of rclpy and mcap that src/ uses, allowed only in the compat modules
PRIVATE_NAMES = {
    '_Writer__statistics', '_Writer__chunk_builder', '_Writer__chunk_size',
    '_Writer__finalize_chunk', '_buffer',                                   # mcap
    '_parameters', '_parameter_overrides', '_allow_undeclared_parameters', '_state_machine',
    '_service_change_state', '_time_source', '_clock_sub', 'RCLError',        # rclpy
}
#: name-mangled private attributes of the libraries' classes (mcap Writer, rclpy Node, ...)
MANGLED_PREFIXES = ('_Writer__', '_Node__', '_LifecycleNodeMixin__', '_Context__', '_Clock__',
                    '_Publisher__', '_Executor__', '_TimeSource__')
#: private modules, by the compat module that alone may import them
PRIVATE_MODULES = {'rclpy.impl': 'rclpy', 'rclpy._': 'rclpy', 'mcap._': 'mcap'}


# -- versions -----------------------------------------------------------------------------------
@pytest.mark.pure
@pytest.mark.parametrize('library, module', [('rclpy', rclpy_compat), ('mcap', mcap_compat)])
def test_installed_version_is_the_one_the_compat_module_was_checked_on(library: str,
                                                                       module: Any) -> None:
    installed = importlib.metadata.version(library)
    if installed.split('.')[:2] != module.CHECKED_ON.split('.')[:2]:
        pytest.fail(f'{library} {installed} is installed but {module.__name__}.CHECKED_ON is '
                    f'{module.CHECKED_ON}: re-check every function of {module.__name__} '
                    f'against {library} {installed} (their docstrings name the internals), '
                    'then set CHECKED_ON', pytrace=False)


# -- mcap ---------------------------------------------------------------------------------------
def _writer(out: BytesIO, **kwargs: Any) -> tuple[Writer, int]:
    writer = Writer(out, **kwargs)
    writer.start(profile='ros2', library='test')
    schema = writer.register_schema('std_msgs/msg/String', 'ros2msg', b'string data')
    return writer, writer.register_channel('/a', 'cdr', schema)


@pytest.mark.pure
def test_writer_statistics_are_the_summary_the_writer_writes() -> None:
    out = BytesIO()
    writer, channel = _writer(out, chunk_size=1 << 20)
    for t in (30, 10, 20):
        writer.add_message(channel, log_time=t, data=b'x' * t, publish_time=t)
    stats = writer_statistics(writer)
    assert (stats.message_count, stats.message_start_time, stats.message_end_time,
            dict(stats.channel_message_counts)) == (3, 10, 30, {channel: 3})
    stats.metadata_count += 7          # the live record: what finish() writes
    writer.finish()
    written = make_reader(BytesIO(out.getvalue())).get_summary().statistics
    assert written is not None
    assert (written.message_count, written.message_start_time, written.message_end_time,
            dict(written.channel_message_counts), written.chunk_count,
            written.metadata_count) == (3, 10, 30, {channel: 3}, 1, 7)


@pytest.mark.pure
def test_chunk_builder_and_record_buffer_hold_the_chunk_in_progress() -> None:
    writer, channel = _writer(BytesIO(), chunk_size=1 << 20)
    builder = writer_chunk_builder(writer)
    writer.add_message(channel, log_time=5, data=b'payload-1', publish_time=5)
    assert (builder.num_messages, builder.message_start_time) == (1, 5)
    buffer = record_buffer(builder.record_writer)
    assert buffer.getvalue().endswith(b'payload-1')
    assert buffer.tell() == builder.record_writer.count
    assert writer_chunk_builder(writer) is builder
    unchunked, _ = _writer(BytesIO(), use_chunking=False)
    assert writer_chunk_builder(unchunked) is None


@pytest.mark.pure
def test_writer_chunk_size_is_the_constructors() -> None:
    assert writer_chunk_size(_writer(BytesIO(), chunk_size=12345)[0]) == 12345
    default = inspect.signature(Writer).parameters['chunk_size'].default
    assert writer_chunk_size(Writer(BytesIO())) == default


@pytest.mark.pure
def test_finalize_chunk_ends_the_chunk_and_a_new_buffer_starts() -> None:
    out = BytesIO()
    writer, channel = _writer(out, chunk_size=1 << 20)
    builder = writer_chunk_builder(writer)
    finalize_chunk(writer)                          # no messages: no chunk
    assert writer_statistics(writer).chunk_count == 0
    writer.add_message(channel, log_time=1, data=b'first', publish_time=1)
    before = record_buffer(builder.record_writer)
    finalize_chunk(writer)
    assert (writer_statistics(writer).chunk_count, builder.num_messages) == (1, 0)
    after = record_buffer(builder.record_writer)
    assert after is not before and after.tell() == 0
    writer.add_message(channel, log_time=2, data=b'second', publish_time=2)
    writer.finish()
    reader = make_reader(BytesIO(out.getvalue()))
    summary = reader.get_summary()
    assert summary is not None and len(summary.chunk_indexes) == 2
    assert [m.data for _, _, m in reader.iter_messages()] == [b'first', b'second']


# -- rclpy --------------------------------------------------------------------------------------
@pytest.fixture
def nodes(context: Any) -> Iterator[list[Any]]:
    """Nodes the test appends, destroyed after it."""
    made: list[Any] = []
    yield made
    for node in made:
        node.destroy_node()
        if hasattr(node, 'trigger_configure'):      # a LifecycleNode
            rclpy_compat.destroy_lifecycle_state_machine(node)


@pytest.mark.graph
def test_rcl_error_class_is_what_rclpy_init_raises() -> None:
    import rclpy
    from rclpy.context import Context
    error = rclpy_compat.rcl_error_class()
    assert error is not RuntimeError
    with pytest.raises(error) as raised:
        rclpy.init(args=['--ros-args', '-r'], context=Context())
    assert raised.type is error


@pytest.mark.graph
def test_parameter_overrides_is_the_dict_declare_parameter_reads(context: Any,
                                                                  nodes: list[Any]) -> None:
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    node = Node('compat_overrides', context=context,
                cli_args=['--ros-args', '-p', 'gain:=2', '-p', 'other:=x'])
    nodes.append(node)
    overrides = rclpy_compat.parameter_overrides(node)
    assert {k: overrides[k].value for k in ('gain', 'other')} == {'gain': 2, 'other': 'x'}
    overrides['gain'] = Parameter('gain', Parameter.Type.DOUBLE, 2.5)
    assert node.declare_parameter('gain', 0.0).value == 2.5
    assert rclpy_compat.parameter_overrides(object()) == {}      # type: ignore[arg-type]


@pytest.mark.graph
@pytest.mark.parametrize('allow', [True, False])
def test_allows_undeclared_parameters_is_what_set_parameters_obeys(
        context: Any, nodes: list[Any], allow: bool) -> None:
    from rclpy.exceptions import ParameterNotDeclaredException
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    node = Node(f'compat_undeclared_{allow}', context=context, allow_undeclared_parameters=allow)
    nodes.append(node)
    assert rclpy_compat.allows_undeclared_parameters(node) is allow
    try:
        accepted = node.set_parameters([Parameter('never_declared', value=1)])[0].successful
    except ParameterNotDeclaredException:
        accepted = False
    assert accepted is allow


def _call(context: Any, server: Any, client_node: Any, srv_type: Any, name: str,
          request: Any) -> Any:
    """Call ``name`` on ``server`` from ``client_node`` through an executor (5 s)."""
    from rclpy.executors import SingleThreadedExecutor
    client = client_node.create_client(srv_type, name)
    executor = SingleThreadedExecutor(context=context)
    try:
        executor.add_node(server)
        executor.add_node(client_node)
        assert client.wait_for_service(timeout_sec=5.0), f'{name} not available'
        future = client.call_async(request)
        executor.spin_until_future_complete(future, timeout_sec=5.0)
        assert future.done(), f'{name} did not answer'
        return future.result()
    finally:
        client_node.destroy_client(client)
        executor.shutdown()


@pytest.mark.graph
def test_state_label_and_transitions_are_what_the_lifecycle_services_answer(
        context: Any, nodes: list[Any]) -> None:
    from lifecycle_msgs.srv import GetAvailableTransitions, GetState
    from rclpy.lifecycle import LifecycleNode
    from rclpy.node import Node
    node = LifecycleNode('compat_lifecycle', context=context)
    asker = Node('compat_lifecycle_asker', context=context)
    nodes.extend([node, asker])
    for step in (None, node.trigger_configure, node.trigger_activate):
        if step is not None:
            step()
        state = _call(context, node, asker, GetState, '/compat_lifecycle/get_state',
                      GetState.Request()).current_state
        listed = _call(context, node, asker, GetAvailableTransitions,
                       '/compat_lifecycle/get_available_transitions',
                       GetAvailableTransitions.Request()).available_transitions
        assert rclpy_compat.lifecycle_state_label(node) == state.label
        assert rclpy_compat.available_transition_ids(node) == {t.transition.id
                                                               for t in listed}
    assert rclpy_compat.lifecycle_state_label(node) == 'active'


@pytest.mark.graph
def test_change_state_service_is_the_one_clients_call(context: Any, nodes: list[Any]) -> None:
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    from rclpy.lifecycle import LifecycleNode
    from rclpy.node import Node
    node = LifecycleNode('compat_change', context=context)
    asker = Node('compat_change_asker', context=context)
    nodes.extend([node, asker])
    service = rclpy_compat.change_state_service(node)
    assert (service.srv_name, service.srv_type) == ('/compat_change/change_state', ChangeState)
    seen: list[int] = []
    handle = service.callback

    def wrapped(request: Any, response: Any) -> Any:
        seen.append(request.transition.id)
        return handle(request, response)

    service.callback = wrapped
    request = ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE))
    assert _call(context, node, asker, ChangeState, '/compat_change/change_state',
                 request).success
    assert seen == [Transition.TRANSITION_CONFIGURE]
    assert rclpy_compat.lifecycle_state_label(node) == 'inactive'


@pytest.mark.graph
def test_destroying_the_state_machine_takes_the_node_off_the_graph(context: Any,
                                                                    nodes: list[Any]) -> None:
    from rclpy.lifecycle import LifecycleNode
    from rclpy.node import Node
    watcher = Node('compat_watcher', context=context)
    nodes.append(watcher)
    node = LifecycleNode('compat_destroyed', context=context)
    assert 'compat_destroyed' in watcher.get_node_names()
    node.destroy_node()          # rclpy leaves the state machine (and the node's handle) alive
    rclpy_compat.destroy_lifecycle_state_machine(node)
    deadline = time.monotonic() + 5.0
    while 'compat_destroyed' in watcher.get_node_names() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert 'compat_destroyed' not in watcher.get_node_names()


@pytest.mark.graph
def test_detach_clock_subscription_leaves_the_clock_to_the_caller(context: Any,
                                                                   nodes: list[Any]) -> None:
    from builtin_interfaces.msg import Time
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock
    sim = Node('compat_sim_time', context=context,
               parameter_overrides=[Parameter('use_sim_time', value=True)])
    wall = Node('compat_wall_time', context=context)
    nodes.extend([sim, wall])

    def clock_subs(node: Any) -> list[Any]:
        return [s for s in node.subscriptions if s.topic_name == '/clock']

    assert len(clock_subs(sim)) == 1 and clock_subs(wall) == []
    source = rclpy_compat.detach_clock_subscription(sim)
    assert source is not None and clock_subs(sim) == []
    source.clock_callback(Clock(clock=Time(sec=7, nanosec=5)))
    assert sim.get_clock().now().nanoseconds == 7_000_000_005     # still on sim time
    assert rclpy_compat.detach_clock_subscription(sim) is None      # nothing left to drop
    assert rclpy_compat.detach_clock_subscription(wall) is None


# -- the scan -----------------------------------------------------------------------------------
def private_uses(tree: ast.AST, compat_of: str | None) -> list[tuple[int, str]]:
    """``(line, what)`` for each library private name and private module import in
    ``tree``; ``compat_of`` (``'rclpy'``, ``'mcap'``) for a compat module, which may use the
    private names and import its own library's private modules."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            modules = ([a.name for a in node.names] if isinstance(node, ast.Import)
                       else [node.module or ''])
            found += [(node.lineno, f'import of {module}') for module in modules
                      for prefix, owner in PRIVATE_MODULES.items()
                      if module.startswith(prefix) and owner != compat_of]
            continue
        if isinstance(node, ast.Attribute):
            name = node.attr
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            name = node.value                  # getattr(node, '_time_source'), setattr, ...
        else:
            continue
        if compat_of is None and (name in PRIVATE_NAMES or name.startswith(MANGLED_PREFIXES)):
            found.append((node.lineno, name))
    return found


@pytest.mark.pure
def test_private_library_names_are_used_only_in_the_compat_modules() -> None:
    compat = {path: library for library, path in COMPAT.items()}
    offences = []
    for path in sorted(SRC.rglob('*.py')):
        tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
        offences += [f'{path.relative_to(SRC)}:{line}: {what}'
                     for line, what in private_uses(tree, compat.get(path))]
    assert not offences, ('rclpy / mcap private names outside rclpy_compat / mcap_compat '
                          '(add a function there): ' + '; '.join(offences))


@pytest.mark.pure
@pytest.mark.parametrize('source, library, expected', [
    ('x = node._parameters', None, ['_parameters']),
    ("s = getattr(node, '_time_source', None)", None, ['_time_source']),
    ('w._Writer__flush()', None, ['_Writer__flush']),
    ('error = _rclpy.RCLError', None, ['RCLError']),
    ('from rclpy.impl.implementation_singleton import rclpy_implementation', None,
     ['import of rclpy.impl.implementation_singleton']),
    ('import rclpy._rclpy_pybind11', 'mcap', ['import of rclpy._rclpy_pybind11']),
    ('from mcap._chunk_builder import ChunkBuilder', 'rclpy',
     ['import of mcap._chunk_builder']),
    ('from rclpy.impl.implementation_singleton import rclpy_implementation', 'rclpy', []),
    ('x = self._lock; y = node.get_parameter("a")', None, []),
])
def test_the_scan_finds_what_it_forbids(source: str, library: str | None,
                                        expected: list[str]) -> None:
    assert [what for _, what in private_uses(ast.parse(source), library)] == expected
