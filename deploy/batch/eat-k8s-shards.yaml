# railquake: the EAT(V) sweep of one config as a Kubernetes Indexed Job (one shard per completion
# index), then a merge Job that writes the sim-cache entry (bit-identical to a one-machine run).
#
#   kubectl apply -f deploy/batch/eat-k8s-shards.yaml
#   kubectl wait --for=condition=complete job/railquake-eat-shards --timeout=1h
#   kubectl apply -f deploy/batch/eat-k8s-merge.yaml
#
# The volume "work" holds the config, the model and record files it names, and receives the shard
# files (eat-shards/) and the entry (the config's cache_dir): a ReadWriteMany PersistentVolumeClaim.
# SHARDS below must equal .spec.completions.
apiVersion: batch/v1
kind: Job
metadata:
  name: railquake-eat-shards
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: registry.example.org/railquake:latest
          command: ["/bin/sh", "-c"]
          args:
            - >-
              exec railquake simulate eat --config /work/railquake.toml
              --shard "${JOB_COMPLETION_INDEX}/${SHARDS}" --out /work/eat-shards
          env:
            - name: SHARDS
              value: "16"
          resources:
            requests:
              cpu: "2"
              memory: 512Mi
          volumeMounts:
            - name: work
              mountPath: /work
      volumes:
        - name: work
          persistentVolumeClaim:
            claimName: railquake-eat-work
