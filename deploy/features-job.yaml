# `raidstore features` split over 4 pods: a Kubernetes Indexed Job gives each pod
# its JOB_COMPLETION_INDEX, and `--shards 4` makes pod I featurise the episodes
# whose id hashes to I. The pods commit to the one store side by side (Delta's
# optimistic concurrency; a conflicting commit is retried), and together write
# exactly the features one process would. A pod that fails is retried alone
# (backoffLimitPerIndex); rerunning the whole Job later only fills what is missing.
#
# Keep `completions`, `parallelism` and `--shards` equal.
apiVersion: batch/v1
kind: Job
metadata:
  name: raidstore-features
  labels:
    app.kubernetes.io/name: raidstore
    app.kubernetes.io/component: features
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 2
  maxFailedIndexes: 4
  ttlSecondsAfterFinished: 86400
  template:
    metadata:
      labels:
        app.kubernetes.io/name: raidstore
        app.kubernetes.io/component: features
    spec:
      restartPolicy: Never
      containers:
        - name: features
          image: ghcr.io/raidstore/raidstore:0.1.0
          command: ["raidstore"]
          args: ["features", "--encoder", "builtin", "--shards", "4"]
          envFrom:
            - secretRef:
                name: raidstore-store
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              memory: 8Gi
