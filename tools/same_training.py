"""Train a tiny teacher and a tiny student for 50 iterations with whichever cabra is on sys.path[0]; save weights."""
import sys

import torch

sys.path.insert(0, sys.argv[1])
out = sys.argv[2]
from cabra_models.networks.student import StudentConfig
from cabra_models.networks.teacher import Teacher, TeacherConfig

try:
    from cabra_models.experiments.rollout import record_student_data
    from cabra_models.training.student import StudentTrainConfig as SC
    from cabra_models.training.student import train_student
    from cabra_models.training.teacher import TeacherTrainConfig as TC
    from cabra_models.training.teacher import train_teacher
except ImportError:
    from cabra_models.train import TrainConfig as TC
    from cabra_models.train import train_teacher
    from cabra_models.train_student import StudentTrainConfig as SC
    from cabra_models.train_student import record_student_data, train_student
import cabra_models; print(cabra_models.__file__)
t = train_teacher(out + "/t", TeacherConfig(n_hidden=16), TC(iterations=50, warm_iterations=20, batch_size=4, eval_every=25, seed=3, lr=3e-3), progress=False)
torch.manual_seed(0)
data = record_student_data(Teacher(TeacherConfig(n_hidden=16)), tasks=["FullReach", "Figure8"], delays=[25])
s = train_student(out + "/s", model_config=StudentConfig(n_hidden=16, n_codes=4), train_config=SC(iterations=50, warm_iterations=20, batch_size=8, eval_every=25, snapshot_every=0), data=data, progress=False)
torch.save({"t": t.state_dict(), "s": s.state_dict()}, out + "/w.pt")
