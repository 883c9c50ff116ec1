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
setup_commands:
  - python3 -m venv ~/uavbs-venv
  - ~/uavbs-venv/bin/pip install torch==2.13.0 && ~/uavbs-venv/bin/pip install -e /opt/uavbs
  - test -s ~/.uavbs-token || python3 -c 'import secrets; print(secrets.token_hex(32))' > ~/.uavbs-token
# Token authentication on every node: the same token file must be on every machine
# (copy the head's ~/.uavbs-token to the workers, e.g. with an extra file_mounts entry).
head_start_ray_commands:
  - ~/uavbs-venv/bin/ray stop
  - RAY_AUTH_MODE=token RAY_AUTH_TOKEN_PATH=~/.uavbs-token ~/uavbs-venv/bin/ray start --head --port=6379 --dashboard-host=0.0.0.0 --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ~/uavbs-venv/bin/ray stop
  - RAY_AUTH_MODE=token RAY_AUTH_TOKEN_PATH=~/.uavbs-token ~/uavbs-venv/bin/ray start --address=$RAY_HEAD_IP:6379
