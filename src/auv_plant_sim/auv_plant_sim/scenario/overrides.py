"""``SECTION.FIELD=VALUE`` overrides of a scenario, shared by ``auv-servo sweep --grid/--random``
and ``auv-servo run --set`` (pure: no rclpy import).

Sections are the scenario's parameter blocks ``plant``, ``sonar``, ``estimator`` and
``controller`` (any field of their dataclasses, e.g. ``plant.tau``, ``controller.eta``,
``estimator.process_noise``, ``sonar.noise_amplitude``) and ``scenario`` for the top-level
numbers (``scenario.setpoint_m``, ``scenario.initial_position_m``, ``scenario.plant_rate_hz``,
...). Values are YAML scalars (``1.5``, ``1e-3``, ``tanh``). An unknown name or a value the
dataclass refuses is a one-line :class:`ValueError` naming the field and what is allowed.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Iterable, Mapping

import yaml

from auv_msgs_util.errors import UserError
from auv_plant_sim.scenario.model import SECTIONS, Scenario

#: Top-level scenario fields that can be overridden (``scenario.NAME``).
SCENARIO_FIELDS = ('setpoint_m', 'initial_position_m', 'coast_timeout_s', 'estimate_timeout_s',
                   'plant_rate_hz', 'sonar_rate_hz', 'control_rate_hz', 'truth_rate_hz',
                   'duration_s', 'seed')
#: Fields that take a batch of values in one simulation (one per sweep point).
VECTOR_SECTIONS = ('plant', 'controller')
#: Fields of other sections that take a batch of values too.
VECTOR_FIELDS = ('estimator.process_noise', 'estimator.measurement_noise',
                 'estimator.gate_threshold')


def is_vector(name: str, value: Any) -> bool:
    """Whether ``SECTION.FIELD`` with numbers like ``value`` can take one value per batch
    column (so sweep points differing in it share a chunk)."""
    return ((check_name(name, '')[0] in VECTOR_SECTIONS or name in VECTOR_FIELDS)
            and not isinstance(value, str))


def section_fields(section: str) -> list[str]:
    """Names of the fields of ``section`` that can be overridden."""
    if section == 'scenario':
        return list(SCENARIO_FIELDS)
    if section not in SECTIONS:
        raise UserError(f'section {section!r} is not known: allowed are '
                         + ', '.join(['scenario', *SECTIONS]))
    return [f.name for f in dataclasses.fields(SECTIONS[section])]


def check_name(name: str, where: str) -> tuple[str, str]:
    """Split ``SECTION.FIELD`` and check that it names an overridable field."""
    section, dot, fld = name.partition('.')
    if not dot or not fld:
        raise UserError(f'{where} {name!r} is not allowed: must be SECTION.FIELD with SECTION '
                         'one of ' + ', '.join(['scenario', *SECTIONS]))
    if section not in ('scenario', *SECTIONS):
        raise UserError(f'{where} {name!r}: section {section!r} is not known: allowed are '
                         + ', '.join(['scenario', *SECTIONS]))
    allowed = section_fields(section)
    if fld not in allowed:
        raise UserError(f'{where} {name!r}: {fld!r} is not a field of {section}: allowed are '
                         + ', '.join(allowed))
    return section, fld


def parse_value(text: str, where: str) -> Any:
    """A YAML scalar: number, string or boolean."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        raise UserError(f'{where} value {text!r} is not a valid YAML scalar') from None
    if value is None or isinstance(value, (list, dict)):
        raise UserError(f'{where} value {text!r} is not allowed: must be a number or a word')
    return value


def parse_assignment(text: str, where: str = '--set') -> tuple[str, str]:
    """Split ``SECTION.FIELD=VALUE`` into the checked name and the raw value text."""
    name, eq, value = text.partition('=')
    if not eq or not value.strip():
        raise UserError(f'{where} {text!r} is not allowed: must be SECTION.FIELD=VALUE')
    name = name.strip()
    check_name(name, where)
    return name, value.strip()


def parse_sets(texts: Iterable[str] | None, where: str = '--set') -> dict[str, Any]:
    """``['plant.tau=0.5', ...]`` -> ``{'plant.tau': 0.5, ...}`` (checked names)."""
    out: dict[str, Any] = {}
    for text in texts or ():
        name, value = parse_assignment(text, where)
        out[name] = parse_value(value, f'{where} {name}')
    return out


def apply_overrides(scenario: Scenario, values: Mapping[str, Any],
                    where: str = '--set') -> Scenario:
    """Return ``scenario`` with ``{'SECTION.FIELD': value}`` applied and validated.

    Values of the ``plant`` and ``controller`` sections and of :data:`VECTOR_FIELDS` may be
    arrays (one per batch column).
    """
    by_section: dict[str, dict[str, Any]] = {}
    for name, value in values.items():
        section, fld = check_name(name, where)
        by_section.setdefault(section, {})[fld] = value
    changes: dict[str, Any] = {}
    for section, fields in by_section.items():
        try:
            if section == 'scenario':
                changes.update(fields)
                continue
            base = getattr(scenario, section)
            if base is None:
                raise UserError('the scenario feeds perfect state (estimator: perfect)')
            changes[section] = base.replace(**fields)
        except (ValueError, TypeError) as exc:
            raise UserError(f'{where} {section}.{", ".join(fields)}: '
                             f'{str(exc).splitlines()[0]}') from None
    try:
        return scenario.replace(**changes)
    except (ValueError, TypeError) as exc:
        raise UserError(f'{where} {", ".join(values)}: {str(exc).splitlines()[0]}') from None
