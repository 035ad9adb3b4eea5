# The store every raidstore pod reads and writes, and the credentials to reach it.
# Copy, fill in, and `kubectl apply -f` it before the other manifests; never commit
# the filled-in copy. Every manifest here takes these variables with `envFrom`.
apiVersion: v1
kind: Secret
metadata:
  name: raidstore-store
  labels:
    app.kubernetes.io/name: raidstore
type: Opaque
stringData:
  RAIDSTORE_STORE: s3://robot-demos/raidstore
  AWS_ACCESS_KEY_ID: REPLACE_ME
  AWS_SECRET_ACCESS_KEY: REPLACE_ME
  AWS_REGION: us-east-1
  # An S3-compatible server other than AWS (MinIO, Ceph RGW): its URL, and whether
  # plain HTTP is allowed. Remove both for AWS S3.
  AWS_ENDPOINT_URL: http://minio.storage.svc:9000
  AWS_ALLOW_HTTP: "true"
