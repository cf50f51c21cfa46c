# A sharded snakefarm run as Kubernetes Indexed Jobs — NOT TESTED HERE (no cluster can run on the project's
# machines); it is the Slurm layout of scale/slurm/step.sh on a ReadWriteMany volume.
#
# Each pod runs step.sh (mounted from the ConfigMap `snakefarm-scale`, made with
#   kubectl create configmap snakefarm-scale --from-file=scale/slurm/step.sh)
# for shard JOB_COMPLETION_INDEX, so a pod that is retried (backoffLimitPerIndex) or rerun skips what has its
# marker. Kubernetes Jobs have no dependencies: apply them in order, waiting for each one,
#   kubectl apply -f farm.yaml -l step=generate && kubectl wait --for=condition=complete job/snakefarm-generate
#   kubectl apply -f farm.yaml -l step=convert  && kubectl wait --for=condition=complete job/snakefarm-convert
#   kubectl apply -f farm.yaml -l step=merge    && kubectl wait --for=condition=complete job/snakefarm-merge
# The image must hold bash, coreutils and the snakefarm binary at /usr/local/bin/snakefarm; the PVC
# `snakefarm-out` (ReadWriteMany) is where shards/, dataset/, _markers/ and _logs/ end up.
# Change SHARDS and `completions` together (they must be equal), and the run settings in the three Jobs alike.
apiVersion: batch/v1
kind: Job
metadata:
  name: snakefarm-generate
  labels: {step: generate}
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 3
  maxFailedIndexes: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: generate
          image: snakefarm:latest
          command: ["bash", "/scale/step.sh", "generate", "$(JOB_COMPLETION_INDEX)", "$(SHARDS)"]
          env:
            - {name: SHARDS, value: "4"}
            - {name: SNAKEFARM_SHARDS, value: "4"}
            - {name: SNAKEFARM_OUT, value: /out}
            - {name: SNAKEFARM_BIN, value: /usr/local/bin/snakefarm}
            - {name: SNAKEFARM_EPISODES, value: "48"}
            - {name: SNAKEFARM_FRAMES_PER_EPISODE, value: "3000"}
            - {name: SNAKEFARM_SEED, value: "7"}
            - {name: SNAKEFARM_JOBS, value: "1"}
            - {name: SNAKEFARM_GENERATE_FLAGS, value: "--preset paper"}
            - {name: SNAKEFARM_CONVERT_FLAGS, value: "--horizons 1,5,10"}
          resources: {requests: {cpu: "1"}}
          volumeMounts:
            - {name: out, mountPath: /out}
            - {name: scale, mountPath: /scale}
      volumes:
        - name: out
          persistentVolumeClaim: {claimName: snakefarm-out}
        - name: scale
          configMap: {name: snakefarm-scale}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: snakefarm-convert
  labels: {step: convert}
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 3
  maxFailedIndexes: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: convert
          image: snakefarm:latest
          command: ["bash", "/scale/step.sh", "convert", "$(JOB_COMPLETION_INDEX)", "$(SHARDS)"]
          env:
            - {name: SHARDS, value: "4"}
            - {name: SNAKEFARM_SHARDS, value: "4"}
            - {name: SNAKEFARM_OUT, value: /out}
            - {name: SNAKEFARM_BIN, value: /usr/local/bin/snakefarm}
            - {name: SNAKEFARM_EPISODES, value: "48"}
            - {name: SNAKEFARM_FRAMES_PER_EPISODE, value: "3000"}
            - {name: SNAKEFARM_SEED, value: "7"}
            - {name: SNAKEFARM_JOBS, value: "1"}
            - {name: SNAKEFARM_GENERATE_FLAGS, value: "--preset paper"}
            - {name: SNAKEFARM_CONVERT_FLAGS, value: "--horizons 1,5,10"}
          resources: {requests: {cpu: "1"}}
          volumeMounts:
            - {name: out, mountPath: /out}
            - {name: scale, mountPath: /scale}
      volumes:
        - name: out
          persistentVolumeClaim: {claimName: snakefarm-out}
        - name: scale
          configMap: {name: snakefarm-scale}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: snakefarm-merge
  labels: {step: merge}
spec:
  completions: 1
  backoffLimit: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: snakefarm:latest
          command: ["bash", "/scale/step.sh", "merge", "$(SHARDS)"]
          env:
            - {name: SHARDS, value: "4"}
            - {name: SNAKEFARM_SHARDS, value: "4"}
            - {name: SNAKEFARM_OUT, value: /out}
            - {name: SNAKEFARM_BIN, value: /usr/local/bin/snakefarm}
            - {name: SNAKEFARM_EPISODES, value: "48"}
            - {name: SNAKEFARM_FRAMES_PER_EPISODE, value: "3000"}
            - {name: SNAKEFARM_SEED, value: "7"}
            - {name: SNAKEFARM_JOBS, value: "1"}
            - {name: SNAKEFARM_GENERATE_FLAGS, value: "--preset paper"}
            - {name: SNAKEFARM_CONVERT_FLAGS, value: "--horizons 1,5,10"}
          resources: {requests: {cpu: "1"}}
          volumeMounts:
            - {name: out, mountPath: /out}
            - {name: scale, mountPath: /scale}
      volumes:
        - name: out
          persistentVolumeClaim: {claimName: snakefarm-out}
        - name: scale
          configMap: {name: snakefarm-scale}
