# The nightly rebuild: ingest new demos, featurise them, fill statistics, rebuild
# the banks whose inputs moved, and move their nightly tags, from the pipeline file
# in the ConfigMap. The rebuild lease in the store already keeps two rebuilds
# apart; `concurrencyPolicy: Forbid` keeps Kubernetes from starting one that would
# only wait for it.
apiVersion: v1
kind: ConfigMap
metadata:
  name: raidstore-pipeline
  labels:
    app.kubernetes.io/name: raidstore
data:
  pipeline.toml: |
    [[source]]
    format = "libero"
    paths = ["s3://robot-demos/incoming/libero/**/*.hdf5"]
    dataset = "libero_spatial"

    [[encoder]]
    encoder = "builtin"

    [[bank]]
    name = "spatial"
    dataset = "libero_spatial"
    encoder = "builtin"
    demos_per_task = 50

    [tags]
    nightly = true
    dated = true
    timezone = "UTC"

    [lease]
    wait_seconds = 600
---
apiVersion: batch/v1
kind: CronJob
metadata:
  name: raidstore-rebuild
  labels:
    app.kubernetes.io/name: raidstore
    app.kubernetes.io/component: rebuild
spec:
  schedule: "0 3 * * *"
  timeZone: Etc/UTC
  concurrencyPolicy: Forbid
  startingDeadlineSeconds: 3600
  successfulJobsHistoryLimit: 7
  failedJobsHistoryLimit: 7
  jobTemplate:
    spec:
      backoffLimit: 2
      template:
        metadata:
          labels:
            app.kubernetes.io/name: raidstore
            app.kubernetes.io/component: rebuild
        spec:
          restartPolicy: Never
          containers:
            - name: rebuild
              image: ghcr.io/raidstore/raidstore:0.1.0
              command: ["raidstore"]
              args: ["rebuild", "--config", "/etc/raidstore/pipeline.toml"]
              envFrom:
                - secretRef:
                    name: raidstore-store
              volumeMounts:
                - name: pipeline
                  mountPath: /etc/raidstore
                  readOnly: true
              resources:
                requests:
                  cpu: "2"
                  memory: 4Gi
          volumes:
            - name: pipeline
              configMap:
                name: raidstore-pipeline
