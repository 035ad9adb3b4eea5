# `raidstore serve`: the read-only Flight SQL endpoint analysts and training jobs
# query (`adbc_driver_flightsql`, grpc://raidstore:50051), behind a Service. It
# rebuilds nothing itself (the CronJob does); each query reads the latest committed
# version of every table, so replicas agree. The bearer token comes from a Secret:
#   kubectl create secret generic raidstore-token --from-file=token=./token
apiVersion: apps/v1
kind: Deployment
metadata:
  name: raidstore-serve
  labels:
    app.kubernetes.io/name: raidstore
    app.kubernetes.io/component: serve
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: raidstore
      app.kubernetes.io/component: serve
  template:
    metadata:
      labels:
        app.kubernetes.io/name: raidstore
        app.kubernetes.io/component: serve
    spec:
      containers:
        - name: serve
          image: ghcr.io/raidstore/raidstore:0.1.0
          command: ["raidstore"]
          args: ["serve", "--addr", "0.0.0.0:50051", "--token-file", "/etc/raidstore/token/token", "--memory-limit", "4GiB"]
          ports:
            - name: flight-sql
              containerPort: 50051
          envFrom:
            - secretRef:
                name: raidstore-store
          volumeMounts:
            - name: token
              mountPath: /etc/raidstore/token
              readOnly: true
          readinessProbe:
            tcpSocket:
              port: flight-sql
            periodSeconds: 10
          livenessProbe:
            tcpSocket:
              port: flight-sql
            initialDelaySeconds: 10
            periodSeconds: 30
          resources:
            requests:
              cpu: "2"
              memory: 6Gi
            limits:
              memory: 8Gi
      # Calls in flight are answered before the endpoint stops.
      terminationGracePeriodSeconds: 120
      volumes:
        - name: token
          secret:
            secretName: raidstore-token
---
apiVersion: v1
kind: Service
metadata:
  name: raidstore
  labels:
    app.kubernetes.io/name: raidstore
    app.kubernetes.io/component: serve
spec:
  selector:
    app.kubernetes.io/name: raidstore
    app.kubernetes.io/component: serve
  ports:
    - name: flight-sql
      port: 50051
      targetPort: flight-sql
