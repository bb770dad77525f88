"""The episodes of a dpdata dataset with `mode == MODE and length > LENGTH`, by pyarrow alone: the
LeRobot episode metadata joined with dpdata/modes.parquet.

usage: filter_episodes.py DATASET MODE LENGTH
Prints the matching episode indices as a JSON list.
"""
import glob
import json
import sys

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq


def main(root, mode, length):
    files = sorted(glob.glob(f"{root}/meta/episodes/*/*.parquet"))
    episodes = pa.concat_tables(
        [pq.read_table(f, columns=["episode_index", "length"]) for f in files]
    )
    modes = pq.read_table(f"{root}/dpdata/modes.parquet", columns=["episode_index", "mode"])
    joined = episodes.join(modes, "episode_index", join_type="left outer")
    mask = pc.and_(pc.equal(joined["mode"], mode), pc.greater(joined["length"], length))
    print(json.dumps(sorted(joined.filter(mask)["episode_index"].to_pylist())))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
