"""Prints a ReplayBuffer zarr's arrays as one JSON object (read with the zarr package).

usage: dump_zarr.py DIR
"""
import json
import sys

import zarr

group = zarr.open_group(sys.argv[1], mode="r")
out = {key: group["data"][key][:].reshape(len(group["data"][key]), -1).tolist() for key in group["data"].array_keys()}
out["episode_ends"] = group["meta"]["episode_ends"][:].tolist()
print(json.dumps(out))
