"""The shared logic of the evidence tools (tools/evidence_block.py): the block rewrite, the
mean ± sd format and the summary comparison, on cases worked out by hand."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest

pytestmark = pytest.mark.pure

PATH = Path(__file__).resolve().parents[1] / 'evidence_block.py'
_spec = importlib.util.spec_from_file_location('evidence_block', PATH)
assert _spec is not None and _spec.loader is not None
eb = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(eb)

PAGE = 'head\n<!-- x:begin -->\nold\nlines\n<!-- x:end -->\ntail\n'


def test_rewrite_replaces_only_the_named_block():
    new = eb.rewrite_block(PAGE, 'x', 'new')
    assert new == 'head\n<!-- x:begin -->\nnew\n<!-- x:end -->\ntail\n'
    # idempotent: rewriting the rewritten page with the same body changes nothing
    once = eb.rewrite_block(PAGE, 'x', 'a\nb')
    assert eb.rewrite_block(once, 'x', 'a\nb') == once


@pytest.mark.parametrize('text, marker', [
    ('head\n<!-- x:end -->\n', '<!-- x:begin -->'),                          # no begin
    ('<!-- x:begin -->\n', '<!-- x:end -->'),                                # no end
    (PAGE + PAGE, '<!-- x:begin -->'),                                       # twice
    ('<!-- x:end -->\n<!-- x:begin -->\n', '<!-- x:end --> comes before'),   # reversed
])
def test_a_page_without_exactly_one_block_names_the_marker(text, marker):
    with pytest.raises(ValueError, match=marker):
        eb.rewrite_block(text, 'x', 'new')


@pytest.mark.parametrize('mean, sd, expected', [
    (0.21412, 0.05203, '0.214 ± 0.052'),        # sd 2 significant digits: 3 places
    (0.05862, 0.003031, '0.0586 ± 0.0030'),     # 4 places, trailing zero kept
    (-3.812, 1.331, '-3.8 ± 1.3'),              # 1 place
    (119.4, 11.6, '119 ± 12'),                  # 0 places
    (-78.19999999999509, 0.0, '-78.2 ± 0'),     # the same in every seed
])
def test_mean_pm_sd_by_hand(mean, sd, expected):
    assert eb.pm(mean, sd) == expected


def test_same_summary_is_relative_and_structural():
    a = {'n': 32, 'x': [1.0, math.nan, None], 'crit': {'none': 0.66}}
    assert eb.same_summary(a, {'n': 32, 'x': [1.0 + 5e-10, math.nan, None],
                               'crit': {'none': 0.66}})
    assert not eb.same_summary(a, {'n': 32, 'x': [1.0 + 2e-9, math.nan, None],
                                   'crit': {'none': 0.66}})
    assert not eb.same_summary(a, {'n': 31, 'x': [1.0, math.nan, None], 'crit': {'none': 0.66}})
    assert not eb.same_summary(a, {'n': 32, 'x': [1.0, 0.0, None], 'crit': {'none': 0.66}})
    assert not eb.same_summary(a, {'n': 32, 'x': [1.0, math.nan, 0.5], 'crit': {'none': 0.66}})
    assert not eb.same_summary(a, {'n': 32, 'x': [1.0, math.nan], 'crit': {'none': 0.66}})
    assert not eb.same_summary(a, {'n': 32, 'x': [1.0, math.nan, None], 'crit': {}})
