"""``lkbench captioner train``: the learned captioner trained on rendered frames (:mod:`lkbench.captioner_training`)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import fields
from pathlib import Path

from lkbench.cli.common import UsageError, check_cores, command_line
from lkbench.output_paths import check_output_file, check_output_folder
from lkbench.semantic.learned_weights import CARD_FILE, WEIGHTS_FILE

__all__ = ["OPTIONS"]


def _cmd_captioner_train(args) -> int:
    check_cores("--threads", args.threads)
    from lkbench.captioner_training import CaptionerTraining, train_captioner  # highway-env, torch

    given = {f.name: getattr(args, f.name) for f in fields(CaptionerTraining) if getattr(args, f.name) is not None}
    settings = CaptionerTraining(**given)  # refuses a count below 1 or a step size not above 0
    out = check_output_folder(args.out, "--out", (WEIGHTS_FILE, CARD_FILE), args.replace)
    frames_file = Path(args.frames_file) if args.frames_file else None
    if frames_file is not None and not frames_file.is_file():
        check_output_file(frames_file, "--frames-file", (".npz",))  # rendered, then written there
    elif frames_file is not None and frames_file.suffix != ".npz":
        raise UsageError(f"--frames-file: {frames_file} (allowed: a path ending in .npz)")
    try:
        card = train_captioner(
            settings, out, command_line(), lambda line: print(line, file=sys.stderr), frames_file, args.threads
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    accuracy = card["validation"]
    for slot, value in accuracy["slot_accuracy"].items():
        print(f"{slot:<12} {value:.3f}")
    print(f"{'exact match':<12} {accuracy['exact_match']:.3f}  ({accuracy['frames']} validation frames)")
    print(f"wrote {out / 'weights.pt'} and {out / 'card.json'}")
    return 0


def _captioner_options(captioner: argparse.ArgumentParser) -> None:
    captioner_cmds = captioner.add_subparsers(dest="captioner_command", required=True, metavar="SUBCOMMAND")
    train = captioner_cmds.add_parser(
        "train", help="render labelled frames, train, write weights.pt and card.json into --out"
    )
    train.add_argument("--out", metavar="DIR", required=True, help="folder for the weights and their card")
    train.add_argument("--frames", type=int, help="rendered training frames, each also mirrored (default 16000)")
    train.add_argument("--epochs", type=int, help="passes over the training frames (default 30)")
    train.add_argument("--batch-size", type=int, help="frames per gradient step (default 128)")
    train.add_argument("--learning-rate", type=float, help="Adam's initial step size, cosine to 0 (default 0.002)")
    train.add_argument("--seed", type=int, help="network, batch order and training episodes (default 0)")
    train.add_argument("--view", choices=["bev", "front"], help="camera view of the frames (default bev)")
    train.add_argument(
        "--frames-file", metavar="FILE.npz", help="read the rendered frames from FILE, or render and write them there"
    )
    train.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    train.add_argument("--replace", action="store_true", help="overwrite the weights and card already in --out")
    train.set_defaults(func=_cmd_captioner_train)


OPTIONS = {"captioner": _captioner_options}
"""Each command of this module: what adds its options and its handler to its sub-parser."""
