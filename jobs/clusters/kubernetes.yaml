# dask-kubernetes operator: a DaskCluster with single-threaded workers that mount the data at the driver's paths.
apiVersion: kubernetes.dask.org/v1
kind: DaskCluster
metadata:
  name: hermes-build
spec:
  worker:
    replicas: 32
    spec:
      containers:
        - name: worker
          image: python:3.11-slim
          command: ["bash", "-c", "pip install hermes-shards && dask worker --name $(DASK_WORKER_NAME) --nthreads 1 --dashboard-address 8788"]
          env:
            - name: DASK_WORKER_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
          resources:
            requests: {cpu: "1", memory: 4Gi}
            limits: {cpu: "1", memory: 6Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: nuscenes-data}
  scheduler:
    spec:
      containers:
        - name: scheduler
          image: python:3.11-slim
          command: ["bash", "-c", "pip install hermes-shards && dask scheduler"]
          ports:
            - {name: tcp-comm, containerPort: 8786, protocol: TCP}
    service:
      type: ClusterIP
      selector:
        dask.org/cluster-name: hermes-build
        dask.org/component: scheduler
      ports:
        - {name: tcp-comm, protocol: TCP, port: 8786, targetPort: tcp-comm}
