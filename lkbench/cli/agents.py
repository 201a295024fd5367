"""``lkbench agents`` (the shipped trained agents, or those of a folder, and their scores) and ``lkbench agents
export``."""

from __future__ import annotations

import argparse
from pathlib import Path

from lkbench.atomic import json_text
from lkbench.levels import test_levels_label
from lkbench.shipped_agents import AGENTS_DIR, AgentCard, agents_in, export_agent

__all__ = ["OPTIONS"]


def _size(size_bytes: int) -> str:
    return f"{size_bytes / 1e6:.1f} MB"


def _driven_on(card: AgentCard, scenario: str) -> str:
    # A family agent's own evaluation drove the family's test levels (its training levels are named so already).
    return test_levels_label(scenario) if scenario == card.trained_on and "family" in card.scenario else scenario


def _cmd_agents(args) -> int:
    folder = Path(args.dir) if args.dir else AGENTS_DIR
    agents = agents_in(folder)
    if args.json:
        print(json_text({"folder": str(folder), "agents": [card.summary() for card in agents.values()]}))
        return 0
    for card in agents.values():
        steps = f"{card.steps:,} steps"
        print(
            f"{card.name:<26} {card.method}, trained on {card.trained_on} ({card.budget} budget, {steps}, "
            f"seed {card.seed}), {_size(card.size_bytes)}"
        )
        driven_on = {scenario: _driven_on(card, scenario) for scenario in card.evaluations}
        width = max([20, *map(len, driven_on.values())])
        for scenario, evaluation in card.evaluations.items():
            metrics, ci = evaluation["metrics"], evaluation["ci95"]
            low, high = ci.get("rmse_m", [float("nan")] * 2)
            print(
                f"  {driven_on[scenario]:<{width}} {evaluation['trials']:>3} trials  RMSE {metrics['rmse_m']:.3f} m "
                f"[{low:.3f}, {high:.3f}]  departures {metrics['departure_rate']:.2f}  failures "
                f"{metrics.get('failure_rate', float('nan')):.2f}  completion {metrics['completion']:.2f}"
            )
    total = sum(card.size_bytes for card in agents.values())
    spec = "agent:NAME" if folder.resolve() == AGENTS_DIR.resolve() else f"agent:{folder / 'NAME.json'}"
    print(f"{len(agents)} agents, {_size(total)} in {folder}; lkbench eval --policy {spec} drives one")
    return 0


def _cmd_agents_export(args) -> int:
    card = export_agent(Path(args.run), args.name, Path(args.out) if args.out else None, args.replace)
    if args.json:
        print(json_text(card.summary()))
    else:
        listed = card.path.parent.resolve() == AGENTS_DIR.resolve()
        use = f"lkbench agents lists it; --policy agent:{card.name}" if listed else f"--policy agent:{card.path}"
        print(f"wrote {card.path} and {card.weights_path.name} ({_size(card.size_bytes)}); {use} drives it")
    return 0


def _agents_options(agents: argparse.ArgumentParser) -> None:
    agents.add_argument("--json", action="store_true", help="print one JSON object: every agent's card summary")
    agents.add_argument(
        "--dir",
        metavar="DIR",
        help="list the agents exported into DIR instead of the shipped ones (agents export --out)",
    )
    agents.set_defaults(func=_cmd_agents)
    agents_cmds = agents.add_subparsers(dest="agents_command", metavar="export")
    export = agents_cmds.add_parser("export", help="make an agent (weights + card) from a finished run folder")
    export.add_argument("run", metavar="RUN_DIR")
    export.add_argument("--name", required=True, help="the agent's name, e.g. ppo-seed4")
    export.add_argument("--out", metavar="DIR", help="where to write it (default: the catalogue of this checkout)")
    export.add_argument("--replace", action="store_true", help="replace an agent of that name there")
    export.add_argument("--json", action="store_true", help="print one JSON object: the new agent's summary")
    export.set_defaults(func=_cmd_agents_export)


OPTIONS = {"agents": _agents_options}
"""Each command of this module: what adds its options and its handler to its sub-parser."""
