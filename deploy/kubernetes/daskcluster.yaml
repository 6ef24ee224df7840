apiVersion: kubernetes.dask.org/v1
kind: DaskCluster
metadata:
  name: sts-reach
spec:
  worker:
    replicas: 4
    spec:
      containers:
        - name: worker
          image: sts-reach:latest
          imagePullPolicy: IfNotPresent
          args: ["dask", "worker", "--name", "$(DASK_WORKER_NAME)", "--nthreads", "1", "--dashboard", "--dashboard-address", "8788"]
          env:
            - {name: NUMBA_NUM_THREADS, value: "1"}
          ports:
            - {name: http-dashboard, containerPort: 8788, protocol: TCP}
          volumeMounts:
            - {name: store, mountPath: /data}
      volumes:
        - name: store
          persistentVolumeClaim: {claimName: sts-reach-store}
  scheduler:
    spec:
      containers:
        - name: scheduler
          image: sts-reach:latest
          imagePullPolicy: IfNotPresent
          args: ["dask", "scheduler"]
          ports:
            - {name: tcp-comm, containerPort: 8786, protocol: TCP}
            - {name: http-dashboard, containerPort: 8787, protocol: TCP}
          readinessProbe:
            httpGet: {port: http-dashboard, path: /health}
            initialDelaySeconds: 5
            periodSeconds: 10
          livenessProbe:
            httpGet: {port: http-dashboard, path: /health}
            initialDelaySeconds: 15
            periodSeconds: 20
    service:
      type: ClusterIP
      selector:
        dask.org/cluster-name: sts-reach
        dask.org/component: scheduler
      ports:
        - {name: tcp-comm, protocol: TCP, port: 8786, targetPort: tcp-comm}
        - {name: http-dashboard, protocol: TCP, port: 8787, targetPort: http-dashboard}
