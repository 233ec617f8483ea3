"""The evidence pages' generated blocks are the rendering of their committed summaries: each
``tools/*_evidence.py`` runs its ensembles into a JSON and renders the page's marked blocks from
it; this fast check keeps a page from drifting from its JSON (the evidence tests beside each
subject check the JSON against a fresh run and the page's claims)."""

from __future__ import annotations

import json

import pytest

from tools_loader import load_tool


@pytest.mark.pure
@pytest.mark.parametrize('tool', ['thruster_evidence', 'latency_evidence', 'quality_evidence'])
def test_page_blocks_are_the_rendering_of_the_committed_summary(tool):
    evidence_tool = load_tool(tool)
    summary = json.loads((evidence_tool.REPO / evidence_tool.SUMMARY).read_text())
    text = (evidence_tool.REPO / evidence_tool.PAGE).read_text()
    assert evidence_tool.rewrite(text, summary) == text, \
        f'{evidence_tool.PAGE} is stale: run tools/{tool}.py --render'
    assert summary['seeds'] >= 32
