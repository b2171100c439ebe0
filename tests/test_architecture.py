"""The layering is a checked contract: the ECU imports neither the plant nor the bench, the
bus layer knows no node, the plant's core knows neither the ECU nor the bench
(pyproject.toml [tool.importlinter]), and no module imports itself through others."""

import grimp
from importlinter.cli import lint_imports

PACKAGES = ("abs_common", "abs_bench", "dbc", "ecu", "plant_emulator")


def test_import_contracts_are_kept():
    assert lint_imports(no_cache=True) == 0


def test_no_import_cycles_between_modules():
    # imports for type annotations only (under TYPE_CHECKING) never run: not a cycle
    graph = grimp.build_graph(*PACKAGES, cache_dir=None, exclude_type_checking_imports=True)
    cycles = []
    for module in sorted(graph.modules):
        for imported in graph.find_modules_directly_imported_by(module):
            if graph.chain_exists(importer=imported, imported=module):
                cycles.append((module, imported))
    assert cycles == []


def test_the_ecu_reaches_only_the_bus_layer_and_the_contract():
    graph = grimp.build_graph(*PACKAGES, cache_dir=None)
    reached = {m.split(".")[0] for m in graph.find_upstream_modules("ecu", as_package=True)}
    assert reached <= {"abs_common", "dbc"}
