# icedrift service on Kubernetes (example). With the default SQLite job store keep
# replicas at 1 (one ReadWriteOnce volume); with ICEDRIFT_DATABASE_URL pointing at
# PostgreSQL several replicas may share the queue (claims are atomic, each replica
# runs its own workers, an expired heartbeat lets another replica take a run over),
# but then the run folders need a ReadWriteMany volume.
#   kubectl create secret generic icedrift --from-literal=api-token=$(openssl rand -hex 32)
#   kubectl apply -f deploy/kubernetes/deployment.yaml
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: icedrift-state
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 50Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: icedrift
  labels: {app: icedrift}
spec:
  replicas: 1
  strategy:
    type: Recreate   # one writer of the SQLite file at a time
  selector:
    matchLabels: {app: icedrift}
  template:
    metadata:
      labels: {app: icedrift}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/path: /metrics
        prometheus.io/port: "8000"
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      terminationGracePeriodSeconds: 45
      containers:
        - name: icedrift
          image: icedrift:0.1.0
          args: ["serve", "--host", "0.0.0.0", "--port", "8000"]
          ports:
            - {name: http, containerPort: 8000}
          env:
            - name: ICEDRIFT_API_TOKEN
              valueFrom:
                secretKeyRef: {name: icedrift, key: api-token}
            - {name: ICEDRIFT_DATA_DIR, value: /data}
            - {name: ICEDRIFT_STATE_DIR, value: /state}
            - {name: ICEDRIFT_MAX_WORKERS, value: "2"}
            - {name: ICEDRIFT_RETENTION_DAYS, value: "14"}
            - {name: ICEDRIFT_LOG_LEVEL, value: INFO}
          readinessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 10
          # liveness asks only that the server answers: /healthz is 503 while the database is
          # down, and restarting the pod would not bring the database back (readiness takes the
          # pod out of the service meanwhile)
          livenessProbe:
            tcpSocket: {port: http}
            initialDelaySeconds: 20
            periodSeconds: 30
            failureThreshold: 3
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {memory: 8Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: ["ALL"]}
          volumeMounts:
            - {name: state, mountPath: /state}
            - {name: data, mountPath: /data, readOnly: true}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: state
          persistentVolumeClaim: {claimName: icedrift-state}
        - name: data
          persistentVolumeClaim: {claimName: icedrift-inputs, readOnly: true}
        - name: tmp
          emptyDir: {}
---
apiVersion: v1
kind: Service
metadata:
  name: icedrift
spec:
  selector: {app: icedrift}
  ports:
    - {name: http, port: 80, targetPort: http}
