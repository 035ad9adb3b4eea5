# The GR-1 features on GPUs: `raidstore features --device cuda` split over 4 pods
# of one GPU each (an Indexed Job, as in features-job.yaml). The encoder spec is
# registered in the store once (`raidstore features --encoder gr1.json` on any
# machine, or a first run), so the pods name it by its registered name.
#
# Keep `completions`, `parallelism` and `--shards` equal.
apiVersion: batch/v1
kind: Job
metadata:
  name: raidstore-features-gpu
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
          image: ghcr.io/raidstore/raidstore:0.1.0-cuda
          command: ["raidstore"]
          args: ["features", "--encoder", "gr1", "--device", "cuda", "--batch", "256", "--shards", "4"]
          envFrom:
            - secretRef:
                name: raidstore-store
          resources:
            requests:
              cpu: "4"
              memory: 8Gi
            limits:
              memory: 16Gi
              nvidia.com/gpu: 1
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
