"""Reads a dpdata Rerun recording with the rerun-sdk of the same version (rerun.experimental.RrdReader,
DataFusion) and checks it against the dataset read independently with pyarrow.

    check_rrd.py demos RRD DATASET EPISODES        EPISODES: comma list
    check_rrd.py coverage RRD DATASET SUMMARY.json (dpdata's --json output)
    check_rrd.py modes RRD SUMMARY.json

Prints one JSON object of what it counted; exits non-zero on the first mismatch."""

import glob
import json
import os
import sys

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
from rerun.experimental import RrdReader

MODE_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
               (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def fail(message):
    print(f"check_rrd: {message}", file=sys.stderr)
    sys.exit(1)


def short_name(feature):
    for prefix in ("observation.images.", "observation."):
        if feature.startswith(prefix):
            return feature[len(prefix):]
    return feature


def flat_names(names, dim):
    if isinstance(names, dict):
        names = [n for v in names.values() for n in (v if isinstance(v, list) else [v])]
    if isinstance(names, list) and names and isinstance(names[0], list):
        names = [n for row in names for n in row]
    if not isinstance(names, list) or len(names) != dim:
        return [str(i) for i in range(dim)]
    return [str(n) if n else str(i) for i, n in enumerate(names)]


def load_store(rrd):
    reader = RrdReader(rrd)
    recordings = reader.recordings()
    if [r.application_id for r in recordings] != ["dpdata"]:
        fail(f"{rrd}: recordings {recordings}, expected one of application dpdata")
    if len(reader.blueprints()) != 1:
        fail(f"{rrd}: {len(reader.blueprints())} blueprints, expected 1")
    rows = {}
    for chunk in reader.stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return reader.stream().collect(), rows


def table(store, index, contents):
    return store.reader(index=index, contents=contents).to_arrow_table()


def column(t, name):
    if name not in t.column_names:
        fail(f"no column {name}; have {t.column_names}")
    return t.column(name).to_pylist()


def rgb(packed):
    return ((packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255)


def dataset_frames(root):
    info = json.load(open(os.path.join(root, "meta/info.json")))
    files = sorted(glob.glob(os.path.join(root, "data/**/*.parquet"), recursive=True))
    frames = pq.ParquetFile(files[0]).read()
    for f in files[1:]:
        frames = pa_concat(frames, pq.read_table(f))
    return info, frames


def pa_concat(a, b):
    import pyarrow as pa
    return pa.concat_tables([a, b])


def check_demos(rrd, root, episodes):
    store, rows = load_store(rrd)
    info, frames = dataset_frames(root)
    fps = info["fps"]
    checked = 0
    images = 0
    for e in episodes:
        ep = frames.filter(pc.equal(frames.column("episode_index"), e))
        n = ep.num_rows
        if n == 0:
            fail(f"dataset has no episode {e}")
        for name, feature in info["features"].items():
            if name in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
                continue
            if feature["dtype"] in ("float32", "float64"):
                dim = int(np.prod(feature["shape"]))
                values = np.array(ep.column(name).to_pylist(), dtype=np.float32).reshape(n, dim)
                names = flat_names(feature.get("names"), dim)
                t = table(store, "frame", f"/episodes/{e}/{short_name(name)}/**")
                if column(t, "frame") != list(range(n)):
                    fail(f"episode {e} {name}: frames {column(t, 'frame')[:5]}... not 0..{n}")
                time_ns = t.column("time").cast("int64").to_pylist()
                if time_ns != [round(f / fps * 1e9) for f in range(n)]:
                    fail(f"episode {e}: time column is not frame / fps")
                for d, dim_name in enumerate(names):
                    col = f"/episodes/{e}/{short_name(name)}/{dim_name}:Scalars:scalars"
                    got = np.array([v[0] for v in column(t, col)])
                    if not np.array_equal(got, values[:, d].astype(np.float64)):
                        fail(f"{col}: values differ from the dataset")
                    checked += n
            elif feature["dtype"] == "image":
                entity = f"/episodes/{e}/images/{short_name(name)}"
                t = table(store, "frame", entity)
                blobs = column(t, f"{entity}:EncodedImage:blob")
                types = column(t, f"{entity}:EncodedImage:media_type")
                expected = [s["bytes"] for s in ep.column(name).to_pylist()]
                if len(blobs) != n or any(bytes(b[0]) != x for b, x in zip(blobs, expected)):
                    fail(f"{entity}: image bytes differ from the dataset's PNGs")
                if any(m[0] != "image/png" for m in types):
                    fail(f"{entity}: media types {set(m[0] for m in types)}")
                images += n
        strip = table(store, None, f"/episodes/{e}/path")
        if len(strip.column_names) == 0:
            fail(f"/episodes/{e}/path missing")
        points = column(strip, f"/episodes/{e}/path:LineStrips2D:strips")[0][0]
        if len(points) != n:
            fail(f"/episodes/{e}/path has {len(points)} points for {n} frames")
        t = table(store, None, f"/episodes/{e}/info")
        text = column(t, f"/episodes/{e}/info:TextDocument:text")[0][0]
        if f"# Episode {e}" not in text or f"length: {n} frames" not in text:
            fail(f"/episodes/{e}/info: {text[:200]}")
    print(json.dumps({"episodes": len(episodes), "values": checked, "images": images,
                      "entities": len(rows), "rows": rows}))


def check_coverage(rrd, root, summary_path):
    store, rows = load_store(rrd)
    summary = json.load(open(summary_path))["coverage"]
    info, frames = dataset_frames(root)
    feature, dims = summary["path"].rsplit(":", 1)
    dims = [int(d) for d in dims.split(",")]
    t = table(store, None, "/coverage/**")
    strips = column(t, "/coverage/paths:LineStrips2D:strips")[0]
    colors = [rgb(c) for c in column(t, "/coverage/paths:LineStrips2D:colors")[0]]
    class_ids = column(t, "/coverage/paths:LineStrips2D:class_ids")[0]
    labels = column(t, "/coverage/paths:LineStrips2D:labels")[0]
    if len(strips) != summary["episodes"]:
        fail(f"{len(strips)} strips for {summary['episodes']} episodes")
    for strip, label in zip(strips, labels):
        e = int(label.split()[-1])
        ep = frames.filter(pc.equal(frames.column("episode_index"), e))
        values = np.array(ep.column(feature).to_pylist(), dtype=np.float32)[:, dims]
        if not np.array_equal(np.array(strip, dtype=np.float32), values):
            fail(f"coverage strip of {label} differs from its {feature} dims {dims}")
    for mode, (m, entry) in enumerate(zip(range(len(summary["modes"])), summary["modes"])):
        members = [i for i, c in enumerate(class_ids) if c == m]
        if any(colors[i] != MODE_COLORS[m] for i in members):
            fail(f"mode {m}: strips of another color")
        if abs(len(members) / len(strips) - entry["share"]) > 1e-9:
            fail(f"mode {m}: {len(members)} strips, share {entry['share']}")
        episodes = sorted(int(labels[i].split()[-1]) for i in members)
        if episodes != sorted(entry["episodes"]):
            fail(f"mode {m}: episodes differ")
    counts = column(t, "/coverage/counts:Tensor:data")[0][0]
    total = int(sum(counts["buffer"]))
    if total != frames.num_rows or total != summary["frames"]:
        fail(f"density counts {total}, dataset frames {frames.num_rows}")
    text = column(t, "/coverage/summary:TextDocument:text")[0][0]
    if f"{summary['episodes']} episodes" not in text:
        fail(f"summary text: {text[:200]}")
    shares = [round(len([c for c in class_ids if c == m]) / len(strips), 6)
              for m in range(len(summary["modes"]))]
    print(json.dumps({"strips": len(strips), "shares": shares, "density_total": total,
                      "entities": len(rows)}))


def check_modes(rrd, summary_path):
    store, rows = load_store(rrd)
    summary = json.load(open(summary_path))["modes"]
    out = []
    for obs in summary:
        e, f = obs["episode"], obs["frame"]
        base = f"/modes/{e}/{f}"
        t = table(store, "frame", f"{base}/chunks")
        if column(t, "frame") != [f]:
            fail(f"{base}/chunks logged at frames {column(t, 'frame')}, not {f}")
        strips = column(t, f"{base}/chunks:LineStrips2D:strips")[0]
        colors = [rgb(c) for c in column(t, f"{base}/chunks:LineStrips2D:colors")[0]]
        if len(strips) != obs["n"]:
            fail(f"{base}: {len(strips)} strips for n = {obs['n']}")
        groups = obs.get("instruction_of")
        if groups is not None:
            # Colored by instruction: each strip its instruction's color.
            for i, (color, group) in enumerate(zip(colors, groups)):
                if color != MODE_COLORS[group % len(MODE_COLORS)]:
                    fail(f"{base}: strip {i} has color {color}, its instruction {group}")
            labels = column(t, f"{base}/chunks:LineStrips2D:labels")[0]
            if labels != [obs["instructions"][g] for g in groups]:
                fail(f"{base}: strip labels {labels[:3]}... are not their instructions")
            shares = [sum(1 for g in groups if g == k) / len(strips)
                      for k in range(len(obs["instructions"]))]
        else:
            for i, (color, label) in enumerate(zip(colors, obs["modes"]["labels"])):
                if color != MODE_COLORS[label]:
                    fail(f"{base}: strip {i} has color {color}, its mode {label}")
            shares = [sum(1 for c in colors if c == MODE_COLORS[m]) / len(strips)
                      for m in range(obs["modes"]["count"])]
            if any(abs(a - b) > 1e-9 for a, b in zip(shares, obs["modes"]["shares"])):
                fail(f"{base}: color shares {shares}, reported {obs['modes']['shares']}")
        points = np.array(strips, dtype=np.float64)           # (n, horizon, 2)
        std = points.std(axis=0)                              # (horizon, 2)
        spread = table(store, "frame", f"{base}/spread/**")
        dims = []
        for name in spread.column_names:
            if name.endswith(":Scalars:scalars"):
                dims.append([v[0] for v in spread.column(name).to_pylist()])
        if len(dims) < 2 or any(len(d) != points.shape[1] for d in dims):
            fail(f"{base}/spread: {len(dims)} series")
        got = np.array(dims[:2]).T
        if not np.allclose(got, std, rtol=1e-4, atol=1e-5):
            fail(f"{base}/spread differs from the std of the strips: {got[:2]} vs {std[:2]}")
        demo = table(store, "frame", f"{base}/demo")
        if len(column(demo, f"{base}/demo:LineStrips2D:strips")[0][0]) != points.shape[1]:
            fail(f"{base}/demo: not one point per chunk step")
        out.append({"episode": e, "frame": f, "strips": len(strips), "shares": shares,
                    "max_spread": float(std.max())})
    print(json.dumps({"observations": out, "entities": len(rows)}))


def check_lineage(rrd):
    """The lineage view's colors (originals grey) and the share bars before and after."""
    store, _ = load_store(rrd)
    t = table(store, None, "/coverage/**")
    colors = [rgb(c) for c in column(t, "/coverage/lineage:LineStrips2D:colors")[0]]
    labels = column(t, "/coverage/lineage:LineStrips2D:labels")[0]
    for color, label in zip(colors, labels):
        original = "(" not in label
        if original != (color == (150, 150, 150)):
            fail(f"{label}: color {color}")
    bars = {}
    for name in ("before", "after"):
        values = column(t, f"/coverage/shares/{name}:BarChart:values")[0][0]
        bars[name] = [round(float(v), 6) for v in values["buffer"]]
    print(json.dumps({"grey": sum(1 for c in colors if c == (150, 150, 150)),
                      "colored": sum(1 for c in colors if c != (150, 150, 150)), **bars}))


def main():
    mode = sys.argv[1]
    if mode == "demos":
        check_demos(sys.argv[2], sys.argv[3], [int(x) for x in sys.argv[4].split(",")])
    elif mode == "coverage":
        check_coverage(sys.argv[2], sys.argv[3], sys.argv[4])
    elif mode == "modes":
        check_modes(sys.argv[2], sys.argv[3])
    elif mode == "lineage":
        check_lineage(sys.argv[2])
    else:
        fail(f"unknown mode {mode}")


if __name__ == "__main__":
    main()
