"""`common.training.Run`: a trainer's run directory, its budget and its resumable log and state."""
import numpy as np
import torch

from common.training import Run


def test_a_resumed_log_of_other_columns_is_rewritten_under_the_new_header(tmp_path):
    run = Run(tmp_path, minutes=1)
    log = tmp_path / "log.csv"
    log.write_text("step,loss\n1,0.5\n2,0.4\n")
    f, writer = run.log(["step", "loss", "choice"], resuming=True)
    writer.writerow([3, 0.3, 0.1])
    f.close()
    assert log.read_text().splitlines() == ["step,loss,choice", "1,0.5,", "2,0.4,", "3,0.3,0.1"]
    f, writer = run.log(["step", "loss", "choice"], resuming=True)        # the same columns: appended
    writer.writerow([4, 0.2, 0.1])
    f.close()
    assert log.read_text().splitlines()[-1] == "4,0.2,0.1" and len(log.read_text().splitlines()) == 5
    f, _ = run.log(["step", "loss", "choice"], resuming=False)             # a new run: a new log
    f.close()
    assert log.read_text().splitlines() == ["step,loss,choice"]


def test_the_budget_ends_at_the_step_limit_or_the_clock_and_progress_follows_the_further(tmp_path):
    run = Run(tmp_path, minutes=60, max_steps=10)
    run.start()
    assert run.running(9) and not run.running(10)
    assert abs(run.progress(5) - 0.5) < 1e-3                 # steps are further along than an hour's clock
    spent = Run(tmp_path, minutes=1)
    spent.start(seconds=61.0)                                 # a resumed run that had used its minute
    assert not spent.running(0) and spent.progress(0) > 1.0


def test_the_optimiser_and_the_sampling_rng_resume_where_they_were(tmp_path):
    run = Run(tmp_path, minutes=1)
    net = torch.nn.Linear(2, 1)
    opt = torch.optim.AdamW(net.parameters(), lr=0.1)
    net(torch.ones(1, 2)).sum().backward()
    opt.step()
    rng = np.random.default_rng(0)
    rng.random(3)
    run.save_state(opt, rng)
    expected = rng.random()
    opt2, rng2 = torch.optim.AdamW(net.parameters(), lr=0.1), np.random.default_rng(1)
    assert Run(tmp_path, minutes=1).restore(opt2, rng2)
    assert rng2.random() == expected
    assert opt2.state_dict()["state"][0]["step"] == opt.state_dict()["state"][0]["step"]
    assert not Run(tmp_path / "fresh", minutes=1).restore(opt2, rng2)
