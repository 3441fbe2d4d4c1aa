"""swarm tables like for like (issue 18, item 7): Part 1 for Table 1, the paper's printed
baseline, the reversible law with mu_hat = 1 and the paper's observer, beside the paper's numbers."""
from __future__ import annotations

from pathlib import Path

import yaml

from bringup_scripts.bringup import topology_file
from bringup_scripts.report import tables


def test_every_variant_is_a_valid_topology() -> None:
    for source in (tables.PART1, "triangle.yaml"):
        path = topology_file.resolve(source)
        for name, (leader_mode, mode, observer) in tables.VARIANTS.items():
            data = tables.variant(path, (1.35, 1.5), mode, leader_mode, observer)
            roles = {r["name"]: r["controller"]["mode"] for r in data["robots"]}
            assert roles["leader"] == leader_mode, name
            assert all(m == mode for n, m in roles.items() if n != "leader"), name
            if observer:
                assert data["observer"]["leader_weight"] == 1.0
            text = yaml.safe_dump(data)
            tmp = Path(f"/tmp/_tables_{name}_{Path(source).stem}.yaml")
            tmp.write_text(text)
            try:
                topology_file.load(tmp)  # parses: every mode is known to its node
            finally:
                tmp.unlink()


def test_the_tables_show_part_1_and_every_column() -> None:
    results = {}
    for level in tables.SLIP_LEVELS:
        for v in tables.PART1_VARIANTS:
            results[(tables.PART1, level, v)] = {"leader_rmse_m": 0.5}
        for v in tables.VARIANTS:
            results[("triangle.yaml", level, v)] = {
                "leader_rmse_m": 0.01, "formation_rmse_m": 0.02, "formation_rmse_after_10s_m": 0.03}
    text = tables.render_like_for_like(results, tables.PART1, "triangle.yaml", 60.0)
    assert "Part 1 (leader.yaml" in text and "Table 2b" in text
    for column in tables.COLUMNS.values():
        assert column in text
    table1 = text.split("Table 1b")[0]
    assert "ours printed law, mu_hat = 1" in table1 and "paper's observer" not in table1
    assert text.count("| severe (1.7, 2) | 1.37 | 0.30 |") == 2  # Table 1 and 1b
