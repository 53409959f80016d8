# The daily forecast as a Kubernetes CronJob (example): `icedrift run` at 00:30 UTC
# on the scene in the "icedrift-daily" ConfigMap, writing into the state volume.
# The scene names its inputs by absolute path under /data (file = "/data/ice.nc"):
# relative paths resolve against the scene file's folder, /config, and `icedrift run`
# reads no ICEDRIFT_* setting (those are the service's).
# ("$$" is a literal "$" for Kubernetes, so the shell sees $(date ...)).
# The alternative is a schedule inside the service: POST /v1/schedules with
# {"name": "daily", "cron": "30 0 * * *", "scene": {...}}.
#   kubectl create configmap icedrift-daily --from-file=daily.toml
#   kubectl apply -f deploy/kubernetes/cronjob.yaml
apiVersion: batch/v1
kind: CronJob
metadata:
  name: icedrift-daily
spec:
  schedule: "30 0 * * *"
  timeZone: "Etc/UTC"
  concurrencyPolicy: Forbid
  startingDeadlineSeconds: 3600
  successfulJobsHistoryLimit: 3
  failedJobsHistoryLimit: 5
  jobTemplate:
    spec:
      backoffLimit: 1
      activeDeadlineSeconds: 21600
      template:
        spec:
          restartPolicy: Never
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            fsGroup: 10001
          containers:
            - name: daily
              image: icedrift:0.1.0
              command: ["/bin/sh", "-c"]
              args:
                - exec icedrift run /config/daily.toml --quiet
                  --out /state/daily/$$(date -u +%Y%m%d)
                  --set start=$$(date -u +%Y-%m-%dT00:00:00Z)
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
                - {name: config, mountPath: /config, readOnly: true}
                - {name: tmp, mountPath: /tmp}
          volumes:
            - name: state
              persistentVolumeClaim: {claimName: icedrift-state}
            - name: data
              persistentVolumeClaim: {claimName: icedrift-inputs, readOnly: true}
            - name: config
              configMap: {name: icedrift-daily}
            - name: tmp
              emptyDir: {}
