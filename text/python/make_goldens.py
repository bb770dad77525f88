"""Writes text/tests/goldens/{minilm,wordllama}.json from the numpy reference (reference.py).

Each golden holds the encoder id, the sha256 of the weights it was made from, the sentences (the
published examples plus three robot instructions), their token ids (MiniLM's with [CLS] and
[SEP], WordLlama's without special tokens) and their L2-normalized embeddings, each float the
shortest decimal that reads back as the same float32.

    /tmp/textvenv/bin/python text/python/make_goldens.py [--encoders DIR]

DIR defaults to $TEXT_ENCODERS, else ~/.local/share/dpdata/text-encoders (make text-encoders).
"""

import argparse
import hashlib
import json
import os
from pathlib import Path

import numpy as np

import reference

ROBOT = [
    "go around the left side of the obstacle",
    "keep the obstacle on your right",
    "push the T-shaped block onto the target",
]
GOLDENS = Path(__file__).resolve().parent.parent / "tests" / "goldens"
ENCODERS = [
    # (golden, encoder id = installed folder, weights file, loader, sentences)
    ("minilm.json", "all-minilm-l6-v2", "model.safetensors", reference.load_minilm, reference.QUICKSTART),
    (
        "wordllama.json",
        "wordllama-l2-256",
        "l2_supercat_256.safetensors",
        reference.load_wordllama,
        [reference.README_QUERY, *reference.README_CANDIDATES],
    ),
]


def sha256(path):
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def dump(value):
    """JSON with one list element per line (a sentence, its token ids, its embedding)."""
    if isinstance(value, list):
        return "[\n" + ",\n".join("  " + json.dumps(v, ensure_ascii=False, separators=(",", ":")) for v in value) + "\n ]"
    return json.dumps(value)


def main():
    default = os.environ.get("TEXT_ENCODERS") or Path.home() / ".local/share/dpdata/text-encoders"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--encoders", type=Path, default=Path(default), help="folder holding the two encoder folders")
    args = parser.parse_args()

    GOLDENS.mkdir(parents=True, exist_ok=True)
    for golden, encoder, weights, load, examples in ENCODERS:
        folder = args.encoders / encoder
        model = load(folder)
        sentences = [*examples, *ROBOT]
        embeddings = reference.embed(model, sentences)
        rows = [[float(str(v)) for v in row] for row in embeddings]  # shortest float32 decimals
        assert (np.array(rows, np.float64).astype(np.float32) == embeddings).all()
        fields = {
            "encoder": encoder,
            "weights_sha256": sha256(folder / weights),
            "sentences": sentences,
            "token_ids": reference.token_ids(model, sentences),
            "embeddings": rows,
        }
        text = "{\n" + ",\n".join(f" {json.dumps(k)}: {dump(v)}" for k, v in fields.items()) + "\n}\n"
        assert json.loads(text) == fields
        (GOLDENS / golden).write_text(text)
        print(f"wrote {GOLDENS / golden}: {len(sentences)} sentences x {embeddings.shape[1]}, {len(text)} bytes")


if __name__ == "__main__":
    main()
