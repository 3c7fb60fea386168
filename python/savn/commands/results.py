"""`savn reproduce`, `savn table`, `savn viz trajectory|failures|tsne|episode`."""

from __future__ import annotations

import sys
from pathlib import Path

from savn.commands import add_config_args, nonneg_int, positive_int


def register(groups) -> None:
    from savn.agent_names import AGENT_NAMES as AGENTS
    from savn.commands.train import SETTINGS
    from savn.reproduce import DEFAULT_AGENTS

    top = groups["top"]
    p = top.add_parser(
        "reproduce",
        help="the report's Table I end to end (pretrain, train, evaluate, tabulate)",
        description="Pre-train the extractor per sound split, train every learned agent in "
        "every setting and seed (run directories under OUT/runs), evaluate them and the "
        "baselines on the config's eval.split (val by default; configs/report.yaml sets test, "
        "the report's protocol), and write OUT/table.md, table.csv and breakdown.md. "
        "Resumable: a finished pre-training, run or evaluation is not redone; an unfinished run "
        "resumes from its last checkpoint.",
    )
    add_config_args(p)
    p.add_argument("--frames", type=int, required=True, help="training frames per run")
    p.add_argument("--seeds", type=int, default=3, help="training seeds per agent (default 3)")
    p.add_argument(
        "--settings", nargs="+", choices=list(SETTINGS), default=None, help="default: all four"
    )
    p.add_argument(
        "--agents",
        nargs="+",
        choices=AGENTS,
        default=None,
        help=f"default: {' '.join(DEFAULT_AGENTS)}",
    )
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=None,
        help="evaluation episodes (eval.episodes) on eval.split",
    )
    p.add_argument("--out", "-o", required=True, help="output folder")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:N]")
    p.add_argument("--no-progress", action="store_true", help="no per-job progress bars")
    p.set_defaults(func=cmd_reproduce)

    p = top.add_parser(
        "table",
        help="Table I from evaluation summaries (Markdown, CSV)",
        description="Rebuild the results table from `savn eval --json` / `savn reproduce` "
        "summaries (files, or folders searched recursively): rows = agents († privileged), "
        "columns = setting x SPL / SR / SNA in percent, mean ± std over the summaries (seeds) "
        "of a cell.",
    )
    p.add_argument("paths", nargs="+", help="summary JSON files or folders")
    p.add_argument(
        "--paper",
        action="store_true",
        help="the report's numbers in parentheses, and above the table what these "
        "evaluations' recorded settings differ in from the report (scenes, sounds, budget)",
    )
    p.add_argument("--csv", default=None, help="also write the table as CSV here")
    p.add_argument("--out", "-o", default=None, help="write the Markdown here (default: print)")
    p.add_argument(
        "--breakdown",
        action="store_true",
        help="also the per-episode breakdown by geodesic distance and start room",
    )
    p.set_defaults(func=cmd_table)

    viz = groups["viz"]
    p = viz.add_parser(
        "trajectory",
        help="several agents' paths on one test episode (PNG)",
        description="The top-down map of the episode's scene (as `savn viz scene`) with each "
        "agent's path, where it stopped, the sources by class, the target and the shortest "
        "path. --runs are evaluation summaries (JSON of `savn eval` or `savn reproduce`, whose "
        "JSONL rows hold each episode's actions and poses) of the same evaluation set.",
    )
    p.add_argument("--runs", nargs="+", required=True, help="evaluation summary JSON files")
    p.add_argument("--labels", nargs="*", default=None, help="legend labels, one per run")
    p.add_argument(
        "--episode",
        type=nonneg_int,
        required=True,
        help="episode id or index in the evaluation set (`savn episodes show` prints both)",
    )
    p.add_argument("--out", "-o", default="trajectory.png")
    p.set_defaults(func=cmd_trajectory)

    p = viz.add_parser(
        "failures",
        help="failure cases of an evaluation, auto-selected, with counts (PNG)",
        description="Classify every failed episode of an evaluation: stopped one step off the "
        "target; timed out oscillating (revisits and in-place turns); walked to a distractor "
        "(ended next to a distractor). Draws one example of each with the counts.",
    )
    p.add_argument("run", help="evaluation summary JSON (of `savn eval` or `savn reproduce`)")
    p.add_argument("--out", "-o", default="failures.png")
    p.add_argument("--json", default=None, help="also write the counts and selections as JSON")
    p.set_defaults(func=cmd_failures)

    p = viz.add_parser(
        "tsne",
        help="t-SNE of a policy's GRU (and audio) features by class pair (PNG)",
        description="Run the policy on test episodes, collect its GRU output h_t at every step "
        "(and the audio encoder's features for disentangler-audio), embed with t-SNE "
        "(scikit-learn) and colour by the classes present. Prints the silhouette score and "
        "the k-NN class-set accuracy of the raw features (higher: more clustered).",
    )
    add_config_args(p)
    p.add_argument("--checkpoint", required=True, help="policy checkpoint or run directory")
    p.add_argument("--episodes", type=positive_int, default=20, help="test episodes to play")
    p.add_argument("--split", choices=["train", "val", "test"], default="test")
    p.add_argument("--pairs", type=int, default=10, help="class sets to show (most frequent)")
    p.add_argument("--max-points", type=positive_int, default=3000, help="steps embedded at most")
    p.add_argument("--out", "-o", default="tsne.png")
    p.add_argument("--json", default=None, help="also write the cluster scores as JSON")
    p.add_argument("--device", default="auto")
    p.set_defaults(func=cmd_tsne)

    p = viz.add_parser(
        "episode",
        help="a video of one episode and the WAV of what the agent heard",
        description="Play one test episode with a policy and write a GIF (imageio; needs the "
        "`viz` extra) of, per step: egocentric RGB and depth, the map with the path so far, the "
        "mixed spectrogram (and the extracted one for the extractor agent), the action and "
        "the policy's probabilities; a PNG contact sheet of the same frames; and the binaural "
        "WAV the agent heard, 1 s per step as rendered.",
    )
    add_config_args(p)
    p.add_argument("--checkpoint", required=True, help="policy checkpoint or run directory")
    p.add_argument(
        "--episode", type=nonneg_int, default=0, help="episode id or index in the evaluation set"
    )
    p.add_argument(
        "--episodes", type=positive_int, default=None, help="size of the test set (eval.episodes)"
    )
    p.add_argument("--split", choices=["train", "val", "test"], default="test")
    p.add_argument("--max-steps", type=positive_int, default=100, help="frames drawn at most")
    p.add_argument("--greedy", action="store_true", help="argmax actions")
    p.add_argument("--out", "-o", default="episode", help="output stem (.gif, .png, .wav)")
    p.add_argument("--device", default="auto")
    p.set_defaults(func=cmd_episode)


def cmd_reproduce(args) -> int:
    from savn.commands import device_arg

    device_arg(args.device)  # checked here: the error names --device
    from savn.reproduce import Reproduction

    r = Reproduction(
        args.out,
        args.frames,
        args.seeds,
        args.settings,
        args.agents,
        args.config,
        args.overrides,
        args.episodes,
        args.device,
        progress=not args.no_progress,
    )
    res = r.run()
    print(res["table"])
    print(f"wrote {Path(args.out) / 'table.md'}, table.csv, breakdown.md")
    return 0


def cmd_table(args) -> int:
    from savn import table
    from savn.fileio import write_text_atomic

    skipped: list = []
    sums = table.collect(args.paths, skipped)
    for path, why in skipped:
        print(f"savn: skipped {path}: {why}", file=sys.stderr)
    agg = table.aggregate(sums)
    md = table.markdown(agg, paper=args.paper)
    if args.paper:
        md = table.differences_markdown(sums) + md
    if args.breakdown:
        md += "\n" + table.breakdown_markdown(table.breakdown(sums))
    if args.out:
        write_text_atomic(args.out, md)
        print(f"wrote {args.out}")
    else:
        print(md, end="")
    if args.csv:
        write_text_atomic(args.csv, table.csv_text(agg, paper=args.paper))
        print(f"wrote {args.csv}")
    return 0


def cmd_trajectory(args) -> int:
    from savn.viz.trajectory import plot_trajectories

    if args.labels and len(args.labels) != len(args.runs):
        from savn import ConfigError

        raise ConfigError(f"--labels: expected {len(args.runs)} labels, got {len(args.labels)}")
    plot_trajectories(args.runs, args.episode, args.out, args.labels)
    print(f"wrote {args.out}")
    return 0


def cmd_failures(args) -> int:
    from savn.viz.failures import plot_failures

    res = plot_failures(args.run, args.out, args.json)
    counts = ", ".join(f"{k} {v}" for k, v in res["counts"].items())
    print(f"{res['failures']} failures of {res['episodes']} episodes: {counts}")
    print(f"wrote {args.out}")
    return 0


def cmd_tsne(args) -> int:
    from savn.commands import device_arg

    device_arg(args.device)  # checked here: the error names --device
    from savn.viz.tsne import plot_tsne

    res = plot_tsne(
        args.checkpoint,
        args.out,
        episodes=args.episodes,
        split=args.split,
        pairs=args.pairs,
        max_points=args.max_points,
        config=args.config,
        overrides=args.overrides,
        device=args.device,
        json_out=args.json,
    )
    for name, sc in res["features"].items():
        print(
            f"{name}: {sc['points']} steps, {sc['class_sets']} class sets; silhouette "
            f"{sc['silhouette']:.3f}, {sc['knn_k']}-NN class-set accuracy {sc['knn_accuracy']:.3f}"
            f" (chance {sc['chance']:.3f})"
        )
    print(f"wrote {args.out}")
    return 0


def cmd_episode(args) -> int:
    from savn.commands import device_arg

    device_arg(args.device)  # checked here: the error names --device
    from savn.viz.episode import render_episode

    res = render_episode(
        args.checkpoint,
        args.out,
        episode=args.episode,
        episodes=args.episodes,
        split=args.split,
        max_steps=args.max_steps,
        greedy=args.greedy,
        config=args.config,
        overrides=args.overrides,
        device=args.device,
    )
    print(
        f"episode {res['episode_id']}: {res['steps']} steps, success {res['success']:.0f}; "
        f"wrote {', '.join(res['files'])}"
    )
    return 0
