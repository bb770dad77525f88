"""Prints, one JSON list per line, the container args of contrib/kubernetes/dpdata-shards.yaml's
indexed Job for every completion index (JOB_COMPLETION_INDEX substituted as Kubernetes does), and
last the merge Job's shell command, so a test can run them against a local folder for /data.

usage: k8s_job_args.py MANIFEST
"""
import json
import sys

import yaml


def main(path):
    shards, merge = list(yaml.safe_load_all(open(path)))
    spec = shards["spec"]
    if spec["completionMode"] != "Indexed":
        sys.exit("the shard Job is not an indexed Job")
    container = spec["template"]["spec"]["containers"][0]
    for index in range(spec["completions"]):
        args = [a.replace("$(JOB_COMPLETION_INDEX)", str(index)) for a in container["args"]]
        print(json.dumps(container["command"] + args))
    print(json.dumps(merge["spec"]["template"]["spec"]["containers"][0]["command"]))


if __name__ == "__main__":
    main(sys.argv[1])
