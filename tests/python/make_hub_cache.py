"""Lays a dataset folder out as a Hugging Face Hub cache, with huggingface_hub's own functions.

usage: make_hub_cache.py DATASET CACHE REPO_ID

Each file is stored once under `CACHE/datasets--ORG--NAME/blobs/<sha256>` and linked from
`snapshots/<revision>/<path>` by the relative symlink `hf_hub_download` creates; `refs/main` names the
revision. Prints the snapshot folder (the dataset root a user points dpdata at), after checking that
`scan_cache_dir` reads the cache back as one dataset repository with every file.
"""

import hashlib
import os
import shutil
import sys

from huggingface_hub import scan_cache_dir
from huggingface_hub.file_download import (
    _cache_commit_hash_for_specific_revision,
    _create_symlink,
    repo_folder_name,
)

REVISION = "0123456789abcdef0123456789abcdef01234567"


def main():
    dataset, cache, repo_id = sys.argv[1:4]
    storage = os.path.join(cache, repo_folder_name(repo_id=repo_id, repo_type="dataset"))
    snapshot = os.path.join(storage, "snapshots", REVISION)
    files = 0
    for folder, _, names in os.walk(dataset):
        for name in sorted(names):
            source = os.path.join(folder, name)
            with open(source, "rb") as f:
                digest = hashlib.sha256(f.read()).hexdigest()
            blob = os.path.join(storage, "blobs", digest)
            os.makedirs(os.path.dirname(blob), exist_ok=True)
            if not os.path.exists(blob):
                shutil.copyfile(source, blob)
            pointer = os.path.join(snapshot, os.path.relpath(source, dataset))
            os.makedirs(os.path.dirname(pointer), exist_ok=True)
            _create_symlink(blob, pointer, new_blob=False)
            files += 1
    _cache_commit_hash_for_specific_revision(storage, "main", REVISION)
    repos = [r for r in scan_cache_dir(cache).repos if r.repo_id == repo_id]
    assert len(repos) == 1 and repos[0].repo_type == "dataset", repos
    revisions = list(repos[0].revisions)
    assert len(revisions) == 1 and revisions[0].nb_files == files, (revisions, files)
    assert os.path.islink(pointer) and not os.path.isabs(os.readlink(pointer))
    print(snapshot)


if __name__ == "__main__":
    main()
