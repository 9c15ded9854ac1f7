# A sharded graph-run as a Kubernetes Indexed Job: pod i (JOB_COMPLETION_INDEX, 0-based) runs
# `--shard (i+1)/N`. Set N in `completions`, `parallelism` and SHARDS alike; the image must
# hold graph-run and the pipelines; /data must be a ReadWriteMany volume every pod mounts.
# Kubernetes has no job dependencies: apply train.yaml first for a suite with Train stages
# (wait for it), then this file, then merge.yaml once this Job is complete (see ../README.md).
apiVersion: batch/v1
kind: Job
metadata:
  name: graph-run-shards
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 4
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: registry.example.org/mocap:latest
          workingDir: /opt/mocap
          env:
            - name: SHARDS
              value: "4"
            - name: PIPELINE
              value: pipelines/demo.ron
            - name: OUT
              value: /data/out/demo
          command: ["/bin/sh", "-c"]
          args:
            - exec graph-run "$PIPELINE" --out "$OUT" --quiet --shard "$((JOB_COMPLETION_INDEX + 1))/$SHARDS"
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
