# A sharded `dpdata ingest` as a Kubernetes indexed Job: pod I writes shard I of 8 (`--shard env/8`
# reads JOB_COMPLETION_INDEX) to the shared volume; a failed index is retried on its own. When the Job
# has completed, run the merge (the second Job below, or `dpdata merge /data/work/shards/* --out ...`).
# The image holds the dpdata binary; the volume holds the logs, the config and the output. Keep
# `completions` and the N of `--shard env/N` equal.
apiVersion: batch/v1
kind: Job
metadata:
  name: dpdata-shards
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimitPerIndex: 2
  maxFailedIndexes: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: ingest
          image: registry.example.com/dpdata:latest
          command: ["dpdata"]
          args: ["ingest", "/data/logs", "--config", "/data/dpdata.toml",
                 "--out", "/data/work/shards/$(JOB_COMPLETION_INDEX)", "--shard", "env/8", "--overwrite"]
          resources:
            requests: {cpu: "2", memory: 4Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: dpdata-data}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: dpdata-merge
spec:
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: registry.example.com/dpdata:latest
          command: ["sh", "-c", "dpdata merge /data/work/shards/* --out /data/dataset --overwrite"]
          resources:
            requests: {cpu: "2", memory: 8Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: dpdata-data}
