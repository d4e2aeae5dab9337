"""factorynav.tasks: the factory world and the five registered navigation tasks.

Importing this package registers FactoryNav-Region1-v0 ... FactoryNav-Region4-v0 and
FactoryNav-Full-v0 with ManiSkill and gymnasium.
"""

import os

# Lavapipe's worker threads cost more than they save on 64x48 pictures: render on the calling
# thread unless the user chose otherwise (must be set before the Vulkan driver loads).
os.environ.setdefault("LP_NUM_THREADS", "0")

from factorynav.tasks.registration import TASKS, TASK_CLASSES  # noqa: F401  (registers the tasks)
from factorynav.tasks.make import make_env, make_vec_env, task_ids  # noqa: F401
