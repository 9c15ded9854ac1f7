# The unsharded part of a sharded suite: its Train stages, once, before shards.yaml.
apiVersion: batch/v1
kind: Job
metadata:
  name: graph-run-train
spec:
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: train
          image: registry.example.org/mocap:latest
          workingDir: /opt/mocap
          command: ["graph-run", "pipelines/demo.ron", "--out", "/data/out/demo", "--quiet", "--train-only"]
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: mocap-data
