"""Hand-made mutation testing of the learning algorithm (#35): each mutant is one textual change
to a file of python/savn that a wrong algorithm would make (the surrogate's min as a max, the
entropy bonus as a penalty, GAE without lambda, ...). Every mutant is applied to a temporary
copy of the package, never to the work tree, and the chosen tests run against that copy: a
mutant is killed when they fail, survived when they pass. docs/testing.md has the table.

    python scripts/mutants.py                       # every mutant, tests/test_algorithms.py
    python scripts/mutants.py --tests tests/test_train.py --only ppo-min-max
    python scripts/mutants.py --json mutants.json   # the result per mutant, machine-readable

Needs the built extension in python/savn (as for the test suite). Exit status 1 when a mutant
survives, 2 on a mutant whose text no longer matches the source (the list needs updating)."""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    name: str
    file: str  # relative to python/savn
    old: str  # must occur exactly once in the file
    new: str
    what: str


M = Mutant
MUTANTS = [
    # --- PPO (rl/ppo.py)
    M("ppo-min-max", "rl/ppo.py", "pg = -torch.min(", "pg = -torch.max(",
      "clipped surrogate: max of the two surrogates instead of the min"),
    M("ppo-no-clip", "rl/ppo.py", "ratio.clamp(1.0 - clip, 1.0 + clip) * adv", "ratio * adv",
      "surrogate not clipped"),
    M("ppo-entropy-sign", "rl/ppo.py", "- cfg.entropy_coef * entropy",
      "+ cfg.entropy_coef * entropy", "entropy bonus with the wrong sign (a penalty)"),
    M("ppo-value-clip-min", "rl/ppo.py", "v_err = torch.max(v_err,", "v_err = torch.min(v_err,",
      "value loss: min of clipped / unclipped errors instead of the max"),
    M("ppo-value-clip-base", "rl/ppo.py", 'v_clip = mb["values"] + (v - mb["values"])',
      'v_clip = v + (v - mb["values"])', "clipped value centred on the new value, not the old"),
    M("ppo-value-coef", "rl/ppo.py", "cfg.value_coef * value_loss", "value_loss",
      "value_coef ignored"),
    M("ppo-value-half", "rl/ppo.py", "value_loss = 0.5 * masked_mean", "value_loss = masked_mean",
      "value loss without its 1/2"),
    M("ppo-stop-coef", "rl/ppo.py", "loss + cfg.stop_coef * stop_loss", "loss + stop_loss",
      "stop_coef ignored"),
    M("ppo-ratio-inverted", "rl/ppo.py", 'ratio = torch.exp(logp - mb["logprobs"])',
      'ratio = torch.exp(mb["logprobs"] - logp)', "ratio pi_old / pi"),
    M("ppo-ratio-detached", "rl/ppo.py", 'ratio = torch.exp(logp - mb["logprobs"])',
      'ratio = torch.exp(logp.detach() - mb["logprobs"])', "no policy gradient (ratio detached)"),
    M("ppo-mask-ignored", "rl/ppo.py", "return (x * w).sum() / w.sum().clamp(min=1.0)",
      "return x.mean()", "invalid (autoreset) steps averaged into every loss"),
    M("ppo-adv-norm-all-steps", "rl/ppo.py", "valid = storage.valid\n",
      "valid = torch.ones_like(storage.valid)\n", "advantages normalised over invalid steps too"),
    M("ppo-adv-norm-no-mean", "rl/ppo.py", "(a - stats[0]) / (stats[1] + 1e-5)",
      "a / (stats[1] + 1e-5)", "advantage normalisation without the mean"),
    M("ppo-adv-norm-off", "rl/ppo.py", "if cfg.norm_adv:", "if False:",
      "advantage normalisation never applied"),
    M("ppo-lr-schedule-off-by-one", "rl/ppo.py", "frac = 1.0 - update / self.total_updates",
      "frac = 1.0 - (update + 1) / self.total_updates", "LR / clip schedule one update early"),
    M("ppo-lr-not-applied", "rl/ppo.py", 'g["lr"] = lr', 'g["lr"] = self.cfg.lr',
      "scheduled LR not given to the optimizer"),
    M("ppo-clip-not-scheduled", "rl/ppo.py", "loss, terms = self.losses(mb, clip)",
      "loss, terms = self.losses(mb, self.cfg.clip)", "surrogate clipped at the unscheduled clip"),
    # --- GAE (rl/storage.py)
    M("gae-no-lambda", "rl/storage.py", "gae = delta + gamma * lam * cont * gae",
      "gae = delta + gamma * cont * gae", "GAE without lambda"),
    M("gae-trunc-as-term", "rl/storage.py", "not_term = (~self.terminated[t]).float()",
      "not_term = (~(self.terminated[t] | self.truncated[t])).float()",
      "truncation treated as termination (no bootstrap)"),
    M("gae-term-as-trunc", "rl/storage.py", "not_term = (~self.terminated[t]).float()",
      "not_term = torch.ones_like(self.values[t])",
      "termination treated as truncation (bootstraps after a Stop)"),
    M("gae-chain-not-cut", "rl/storage.py",
      "cont = (~(self.terminated[t] | self.truncated[t])).float()",
      "cont = torch.ones_like(self.values[t])", "GAE chained across episode ends"),
    M("gae-invalid-kept", "rl/storage.py", "self.advantages *= self.valid.float()", "pass",
      "reset transitions keep an advantage"),
    M("gae-returns-no-values", "rl/storage.py", "self.returns = self.advantages + self.values",
      "self.returns = self.advantages", "returns = advantages (V not added)"),
    M("gae-bootstrap-own-value", "rl/storage.py",
      "next_v = last_value if t == self.steps - 1 else self.values[t + 1]",
      "next_v = last_value if t == self.steps - 1 else self.values[t]",
      "TD target bootstraps from V(s_t), not V(s_t+1)"),
    M("gae-last-value-ignored", "rl/storage.py",
      "next_v = last_value if t == self.steps - 1 else self.values[t + 1]",
      "next_v = 0 * last_value if t == self.steps - 1 else self.values[t + 1]",
      "rollout's end not bootstrapped"),
    # --- the extractor path (models/unet.py, models/policy.py)
    M("unet-mask-bypassed", "models/unet.py",
      "return self.mask(mixture, target_class) * mixture", "return mixture",
      "extractor passes the mixture through"),
    M("unet-mask-only", "models/unet.py",
      "return self.mask(mixture, target_class) * mixture",
      "return self.mask(mixture, target_class)", "estimate = the mask, not mask (.) mixture"),
    M("unet-label-ignored", "models/unet.py",
      "label = label_plane(target_class, mixture, self.num_classes)",
      "label = label_plane(torch.zeros_like(target_class), mixture, self.num_classes)",
      "U-Net ignores the class label"),
    M("agent-label-ignored", "models/policy.py",
      'self.extractor.estimate(obs[self.audio_key], obs["target_class"])',
      'self.extractor.estimate(obs[self.audio_key], 0 * obs["target_class"])',
      "extractor agent asks for class 0 always"),
    M("agent-hears-mixture", "models/policy.py",
      '        if "audio_est" in obs:  # computed at rollout time (`precompute`)\n',
      "        return obs[self.audio_key]\n        if True:\n",
      "extractor agent's encoder reads the mixture"),
    M("agent-recomputes-estimate", "models/policy.py",
      '        if "audio_est" in obs:  # computed at rollout time (`precompute`)\n',
      "        if False:\n", "stored estimate ignored (U-Net rerun every epoch)"),
    M("label-plane-raw-id", "models/policy.py",
      "value = (target_class.to(like.dtype) + 1.0) / float(num_classes)",
      "value = target_class.to(like.dtype)", "label plane holds the raw class id"),
    M("disaudio-reg-detached", "models/policy.py",
      "    def reg_features(self, out):\n        return out.extras[\"audio\"]",
      "    def reg_features(self, out):\n        return out.extras[\"audio\"].detach()",
      "disentangler-audio regulariser moves no weight (detached)"),
    M("disaudio-reg-present", "models/policy.py",
      "return (1.0 - classes_present).repeat_interleave(",
      "return classes_present.repeat_interleave(", "regulariser on present, not absent, classes"),
    # --- evaluation (evaluate.py): run with
    #     --tests tests/test_train.py -k learned_recurrent --only eval-state-not-reset
    M("eval-state-not-reset", "evaluate.py", "out = self.agent(x, self.hidden, first.view(1, -1))",
      "out = self.agent(x, self.hidden, (first & False).view(1, -1))",
      "evaluation carries the GRU state across episodes"),
    M("disaudio-all-blocks", "models/policy.py",
      'return target_block(a, obs["target_class"], self.cfg.class_block)',
      'return a[:, : self.cfg.class_block]', "GRU sees block 0, not the target class's"),
]  # fmt: skip


def apply(root: Path, m: Mutant) -> None:
    p = root / m.file
    text = p.read_text()
    if text.count(m.old) != 1:
        raise LookupError(f"mutant {m.name}: {m.file} holds its text {text.count(m.old)} times")
    p.write_text(text.replace(m.old, m.new))


def run_tests(
    pkg_parent: Path, tests: list[str], timeout: float, extra: list[str]
) -> tuple[str, list[str], float]:
    env = dict(os.environ, PYTHONPATH=str(pkg_parent), PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rf", *extra, *tests]
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", [], time.perf_counter() - t0
    dt = time.perf_counter() - t0
    failed = sorted(set(re.findall(r"^FAILED (\S+?)(?: - |$)", r.stdout, re.M)))
    status = {0: "survived", 1: "killed"}.get(r.returncode, f"error (rc {r.returncode})")
    if status.startswith("error"):
        failed = [r.stdout[-2000:] + r.stderr[-2000:]]
    return status, failed, dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--tests", nargs="+", default=["tests/test_algorithms.py"])
    ap.add_argument("--only", default="", help="comma-separated mutant names")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per mutant")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("-k", dest="keyword", default=None, help="pytest -k expression")
    ap.add_argument("-x", dest="first", action="store_true", help="stop at the first failure")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTANTS if not args.only or m.name in args.only.split(",")]
    if args.list:
        for m in chosen:
            print(f"{m.name:28s} {m.file:18s} {m.what}")
        return 0
    src = ROOT / "python" / "savn"
    ext = sorted(src.glob("_sim*.so"))
    if not ext:  # `maturin develop` may have put it beside an installed copy
        import importlib.util

        spec = importlib.util.find_spec("savn._sim")
        if spec is None or not spec.origin or not spec.origin.endswith(".so"):
            print("no built extension savn._sim (_sim*.so): `make setup` first", file=sys.stderr)
            return 2
        ext = [Path(spec.origin)]
    extra = (["-k", args.keyword] if args.keyword else []) + (["-x"] if args.first else [])
    results = []
    with tempfile.TemporaryDirectory(prefix="savn-mutants-") as tmp:
        parent = Path(tmp) / "python"
        pkg = parent / "savn"
        shutil.copytree(src, pkg, ignore=shutil.ignore_patterns("__pycache__"))
        if not any(pkg.glob("_sim*.so")):
            shutil.copy2(ext[0], pkg / ext[0].name)
        status, failed, dt = run_tests(parent, args.tests, args.timeout, extra)
        print(f"{'(unmutated)':28s} {status:9s} {dt:6.1f} s", flush=True)
        if status != "survived":
            print("the tests fail without a mutant:", *failed, sep="\n", file=sys.stderr)
            return 2
        for m in chosen:
            original = (pkg / m.file).read_text()
            try:
                apply(pkg, m)
            except LookupError as e:
                print(e, file=sys.stderr)
                return 2
            try:
                status, failed, dt = run_tests(parent, args.tests, args.timeout, extra)
            finally:
                (pkg / m.file).write_text(original)
            short = [f.split("::", 1)[-1] for f in failed] if status == "killed" else failed
            print(f"{m.name:28s} {status:9s} {dt:6.1f} s  {', '.join(short)[:200]}", flush=True)
            results.append({**m.__dict__, "status": status, "failed": short, "seconds": dt})
    killed = sum(r["status"] == "killed" for r in results)
    print(f"{killed} of {len(results)} mutants killed by {' '.join(args.tests)}")
    if args.json:
        doc = {"tests": args.tests, "pytest_args": extra, "mutants": results}
        args.json.write_text(json.dumps(doc, indent=1))
    return 0 if killed == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
