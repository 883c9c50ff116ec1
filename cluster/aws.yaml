# Ray cluster launcher on AWS (an example): `ray up cluster/aws.yaml`.
# Results should go to shared storage: `uavbs submit CONFIG --storage s3://BUCKET/uavbs`.
cluster_name: uavbs-aws
max_workers: 8
provider:
  type: aws
  region: eu-west-1
auth:
  ssh_user: ubuntu
available_node_types:
  head:
    node_config: {InstanceType: c7i.2xlarge, ImageId: ami-REPLACE-ubuntu-22.04}
    resources: {}
  cpu_worker:
    min_workers: 0
    max_workers: 8
    node_config: {InstanceType: c7i.4xlarge, ImageId: ami-REPLACE-ubuntu-22.04}
    resources: {}
head_node_type: head
file_mounts:
  /opt/uavbs: .               # this checkout
  # one token for every node and for the clients: make it once on this machine with
  # mkdir -p ~/.uavbs-cluster && python3 -c 'import secrets; print(secrets.token_hex(32))' > ~/.uavbs-cluster/auth_token
  ~/.uavbs-cluster/auth_token: ~/.uavbs-cluster/auth_token
setup_commands:
  - sudo apt-get update && sudo apt-get install -y python3.11-venv
  - python3.11 -m venv ~/uavbs-venv
  - ~/uavbs-venv/bin/pip install torch==2.13.0 && ~/uavbs-venv/bin/pip install -e /opt/uavbs boto3
# The same scripts as on one machine (cluster/start-head.sh, cluster/start-node.sh: token
# authentication, their own process group and temp dir), on each machine's own address.
head_start_ray_commands:
  - ~/uavbs-venv/bin/ray stop
  - NODE_IP=auto NUM_CPUS= DASHBOARD_HOST=0.0.0.0 PATH=~/uavbs-venv/bin:$PATH bash /opt/uavbs/cluster/start-head.sh --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ~/uavbs-venv/bin/ray stop
  - PATH=~/uavbs-venv/bin:$PATH bash /opt/uavbs/cluster/start-node.sh
