# railquake: merges the shards of deploy/batch/eat-k8s-shards.yaml into the sim-cache entry. Apply
# after Job railquake-eat-shards has completed (same volume).
apiVersion: batch/v1
kind: Job
metadata:
  name: railquake-eat-merge
spec:
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: registry.example.org/railquake:latest
          command:
            - railquake
            - simulate
            - eat
            - --config
            - /work/railquake.toml
            - --merge
            - /work/eat-shards
          volumeMounts:
            - name: work
              mountPath: /work
      volumes:
        - name: work
          persistentVolumeClaim:
            claimName: railquake-eat-work
