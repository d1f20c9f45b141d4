"""The app's modules form no import cycle, TYPE_CHECKING imports included, and
the window's parts never import the window."""

from __future__ import annotations

import pytest

grimp = pytest.importorskip("grimp")


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph("woolview", exclude_type_checking_imports=False)


def test_no_app_module_imports_a_module_that_imports_it_back(graph):
    app = sorted(m for m in graph.modules if m.startswith("woolview.app"))
    assert "woolview.app.main_window" in app and len(app) > 20
    cycles = [(a, chain) for a in app for b in sorted(graph.find_modules_directly_imported_by(a))
              if (chain := graph.find_shortest_chain(b, a))]
    assert cycles == []


def test_only_the_entry_point_imports_the_window(graph):
    importers = graph.find_modules_that_directly_import("woolview.app.main_window")
    assert {m for m in importers if m.startswith("woolview.")} == {"woolview.app"}
