"""Multi-host training: ``jax.distributed.initialize`` from environment variables.

Every process runs the same command with

  DELIGHTMONO_COORDINATOR=host:port   process 0's address; process 0 starts the coordinator service on that port
  DELIGHTMONO_NUM_PROCESSES=N
  DELIGHTMONO_PROCESS_ID=i            0 .. N-1, distinct per process

Without them, a job that a cluster manager started as several processes (a Slurm step of more than one task, or
Open MPI's ``mpirun -n N`` with N > 1) is joined by ``jax.distributed.initialize()`` alone, which reads the
manager's own variables (JAX's cluster detection); one process is a single-host run.

After initialisation ``jax.devices()`` lists the devices of every process, ``sharding.make_mesh()`` spans them
and each process feeds ``batch_size / N`` items through ``sharding.shard_batch``. On CPU the cross-process
collectives are gloo over TCP (jax 0.10's default ``jax_cpu_collectives_implementation``). The coordinator binds
to every interface unless ``JAX_COORDINATOR_BIND_ADDRESS`` (read by JAX) says otherwise.
"""
import os

import jax

COORDINATOR = "DELIGHTMONO_COORDINATOR"
NUM_PROCESSES = "DELIGHTMONO_NUM_PROCESSES"
PROCESS_ID = "DELIGHTMONO_PROCESS_ID"


def _int(environ, name: str) -> int:
  value = environ.get(name)
  if value is None:
    raise ValueError(f"{COORDINATOR} is set but {name} is not; multi-host training needs {COORDINATOR}, "
                     f"{NUM_PROCESSES} and {PROCESS_ID}")
  try:
    return int(value)
  except ValueError:
    raise ValueError(f"{name} must be an integer, got {value!r}") from None


def distributed_args(environ=None) -> dict | None:
  """``jax.distributed.initialize`` keyword arguments from the environment, or None without a coordinator."""
  environ = os.environ if environ is None else environ
  coordinator = environ.get(COORDINATOR)
  if not coordinator:
    return None
  if ":" not in coordinator:
    raise ValueError(f"{COORDINATOR} must be host:port, got {coordinator!r}")
  num_processes, process_id = _int(environ, NUM_PROCESSES), _int(environ, PROCESS_ID)
  if num_processes < 1 or not 0 <= process_id < num_processes:
    raise ValueError(f"{PROCESS_ID} must be in [0, {NUM_PROCESSES}={num_processes}), got {process_id}")
  return {"coordinator_address": coordinator, "num_processes": num_processes, "process_id": process_id}


# a cluster manager's variables that JAX's detection reads (jax/_src/clusters): the ones it needs, and the count
CLUSTERS = {
    "Slurm": (("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_NTASKS", "SLURM_PROCID", "SLURM_LOCALID"),
              "SLURM_NTASKS"),
    "Open MPI": (("OMPI_MCA_orte_hnp_uri", "OMPI_COMM_WORLD_SIZE", "OMPI_COMM_WORLD_RANK"), "OMPI_COMM_WORLD_SIZE"),
}


def detected_cluster(environ=None) -> str | None:
  """The cluster manager that started this process as one of several, by the variables JAX detects it by; else
  None."""
  environ = os.environ if environ is None else environ
  for name, (required, count) in CLUSTERS.items():
    if all(var in environ for var in required) and environ[count].strip().isdigit() and int(environ[count]) > 1:
      return name
  return None


def initialize_from_env(environ=None) -> str | None:
  """Joins the multi-process run the environment describes -> how ("DELIGHTMONO_COORDINATOR", or the cluster
  manager's name), None for a single-process run. Call it before any JAX computation (JAX refuses once its backends
  exist)."""
  args = distributed_args(environ)
  if args is not None:
    jax.distributed.initialize(**args)
    return COORDINATOR
  cluster = detected_cluster(environ)
  if cluster is not None:
    jax.distributed.initialize()
  return cluster
