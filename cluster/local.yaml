# Ray cluster launcher, on-prem machines ("local" provider): `ray up cluster/local.yaml`.
# Every machine needs Python 3.11 and the same packages as the head; the setup commands
# below install them into a venv (CPU torch first, so no CUDA build is pulled).
cluster_name: uavbs
provider:
  type: local
  head_ip: 10.0.0.10          # replace with your head machine
  worker_ips: [10.0.0.11, 10.0.0.12]
auth:
  ssh_user: ubuntu
  ssh_private_key: ~/.ssh/id_ed25519
min_workers: 2
max_workers: 2
file_mounts:
  /opt/uavbs: .               # this checkout
  # one token for every node and for the clients: make it once on this machine with
  # mkdir -p ~/.uavbs-cluster && python3 -c 'import secrets; print(secrets.token_hex(32))' > ~/.uavbs-cluster/auth_token
  ~/.uavbs-cluster/auth_token: ~/.uavbs-cluster/auth_token
setup_commands:
  - python3 -m venv ~/uavbs-venv
  - ~/uavbs-venv/bin/pip install torch==2.13.0 && ~/uavbs-venv/bin/pip install -e /opt/uavbs
# The same scripts as on one machine (cluster/start-head.sh, cluster/start-node.sh: token
# authentication, their own process group and temp dir), on each machine's own address.
head_start_ray_commands:
  - ~/uavbs-venv/bin/ray stop
  - NODE_IP=auto NUM_CPUS= DASHBOARD_HOST=0.0.0.0 PATH=~/uavbs-venv/bin:$PATH bash /opt/uavbs/cluster/start-head.sh --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ~/uavbs-venv/bin/ray stop
  - PATH=~/uavbs-venv/bin:$PATH bash /opt/uavbs/cluster/start-node.sh
