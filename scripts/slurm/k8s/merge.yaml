# Combines the shards in /data/out/demo into what the unsharded run writes there; apply once
# the Indexed Job graph-run-shards is complete.
apiVersion: batch/v1
kind: Job
metadata:
  name: graph-run-merge
spec:
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: registry.example.org/mocap:latest
          workingDir: /opt/mocap
          command: ["graph-run", "merge", "/data/out/demo"]
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: mocap-data
