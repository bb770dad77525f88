"""Can a frozen encoder's vectors tell the language task's held-out paraphrases apart?

A study, not a test: the best a readout of the sentence vector alone could do. For each encoder,
a logistic regression (L2 1e-3, 3,000 full-batch steps) is fitted on the vectors of the way-round
training phrasings (schemas' `sample_task::PHRASINGS`, left = 0, right = 1), then asked for the
held-out paraphrases (`HELD_OUT`). A second fit adds three reversed constructions a side to the
training phrasings ("with the obstacle on your right, go up" asks for the left way), the fix a
data-side answer would try. A probability near 0.5, or on the wrong side, means no policy reading
only that vector can follow the paraphrase.

    .venv/bin/python text/python/probe.py --dpdata $CARGO_TARGET_DIR/release/dpdata
"""

import argparse
import json
import subprocess

import numpy as np

LEFT = [
    "go around the left side of the obstacle",
    "pass the obstacle on the left",
    "go left around the obstacle to the goal",
    "take the left way around the obstacle",
]
REVERSED_LEFT = [
    "with the obstacle on your right, go up",
    "leave the obstacle to your right side",
    "the obstacle stays at your right hand",
]
HELD_OUT = [
    ("keep the obstacle on your right", 0),
    ("take the path on the left", 0),
    ("keep the obstacle on your left", 1),
    ("take the path on the right", 1),
]


def embed(dpdata, encoder, texts):
    out = subprocess.run(
        [dpdata, "embed", "--json", "--text-encoder", encoder, *texts],
        capture_output=True, text=True, check=True,
    ).stdout
    return np.array([i["vector"] for i in json.loads(out)["instructions"]], dtype=np.float64)


def fit(x, y, steps=3000, rate=0.5, l2=1e-3):
    w, b = np.zeros(x.shape[1]), 0.0
    for _ in range(steps):
        g = 1 / (1 + np.exp(-(x @ w + b))) - y
        w -= rate * (x.T @ g / len(y) + l2 * w)
        b -= rate * g.mean()
    return lambda v: 1 / (1 + np.exp(-(v @ w + b)))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dpdata", required=True)
    args = parser.parse_args()
    right = [t.replace("left", "right") for t in LEFT]
    reversed_right = [t.replace("right", "left") for t in REVERSED_LEFT]
    print("| encoder | training phrasings | " + " | ".join(f'"{t}" (asks {"LR"[s]})' for t, s in HELD_OUT) + " | followed |")
    print("|---" * (len(HELD_OUT) + 3) + "|")
    for encoder in ["minilm", "wordllama"]:
        for name, left, rright in [
            ("4 a side", LEFT, right),
            ("4 + 3 reversed a side", LEFT + REVERSED_LEFT, right + reversed_right),
        ]:
            texts = left + rright + [t for t, _ in HELD_OUT]
            x = embed(args.dpdata, encoder, texts)
            n = len(left) + len(rright)
            probe = fit(x[:n], np.array([0.0] * len(left) + [1.0] * len(rright)))
            p = probe(x[n:])
            right_side = sum(int((q > 0.5) == bool(s)) for q, (_, s) in zip(p, HELD_OUT))
            cells = " | ".join(f"P(right) {q:.2f}" for q in p)
            print(f"| {encoder} | {name} | {cells} | {right_side} of {len(HELD_OUT)} |")


if __name__ == "__main__":
    main()
