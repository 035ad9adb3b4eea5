# A Ballista cluster for `raidstore sql --cluster df://raidstore-scheduler:50050`
# (and `serve --cluster`), from the same image: one scheduler and N executors.
# Executors read the tables' Parquet files straight from the store, with the
# credentials of the Secret.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: raidstore-scheduler
  labels:
    app.kubernetes.io/name: raidstore
    app.kubernetes.io/component: scheduler
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: raidstore
      app.kubernetes.io/component: scheduler
  template:
    metadata:
      labels:
        app.kubernetes.io/name: raidstore
        app.kubernetes.io/component: scheduler
    spec:
      containers:
        - name: scheduler
          image: ghcr.io/raidstore/raidstore:0.1.0
          command: ["raidstore"]
          args: ["cluster", "scheduler", "--bind", "0.0.0.0:50050", "--external-host", "raidstore-scheduler"]
          ports:
            - name: scheduler
              containerPort: 50050
          envFrom:
            - secretRef:
                name: raidstore-store
          readinessProbe:
            tcpSocket:
              port: scheduler
            periodSeconds: 10
---
apiVersion: v1
kind: Service
metadata:
  name: raidstore-scheduler
  labels:
    app.kubernetes.io/name: raidstore
    app.kubernetes.io/component: scheduler
spec:
  selector:
    app.kubernetes.io/name: raidstore
    app.kubernetes.io/component: scheduler
  ports:
    - name: scheduler
      port: 50050
      targetPort: scheduler
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: raidstore-executor
  labels:
    app.kubernetes.io/name: raidstore
    app.kubernetes.io/component: executor
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: raidstore
      app.kubernetes.io/component: executor
  template:
    metadata:
      labels:
        app.kubernetes.io/name: raidstore
        app.kubernetes.io/component: executor
    spec:
      containers:
        - name: executor
          image: ghcr.io/raidstore/raidstore:0.1.0
          command: ["raidstore"]
          # The pod's IP is how the scheduler and the other executors reach it.
          args: ["cluster", "executor", "--scheduler", "raidstore-scheduler:50050", "--bind-host", "0.0.0.0", "--external-host", "$(POD_IP)", "--port", "50051", "--grpc-port", "50052", "--work-dir", "/scratch"]
          env:
            - name: POD_IP
              valueFrom:
                fieldRef:
                  fieldPath: status.podIP
          envFrom:
            - secretRef:
                name: raidstore-store
          ports:
            - name: flight
              containerPort: 50051
            - name: grpc
              containerPort: 50052
          volumeMounts:
            - name: scratch
              mountPath: /scratch
          resources:
            requests:
              cpu: "4"
              memory: 8Gi
      volumes:
        - name: scratch
          emptyDir: {}
