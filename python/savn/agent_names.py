"""The agent names, without importing torch (the CLI builds its parsers from them; the
registry in `savn.models` is checked against them by the tests)."""

LEARNED_NAMES = ("avnav-label", "disentangler", "disentangler-audio", "extractor", "oracle-audio")
BASELINE_NAMES = ("random-perfect-stop", "forward-perfect-stop")
AGENT_NAMES = (*LEARNED_NAMES, *BASELINE_NAMES)
