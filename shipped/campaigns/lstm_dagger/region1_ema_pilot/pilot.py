"""Pilot: weight EMA alongside the seed-21 control stretch's fits (same pool, same RNG): raw vs EMA
students on the 100 validation episodes, rounds 18-21."""
import copy, dataclasses, json, multiprocessing as mp, sys, time
from pathlib import Path
import numpy as np, torch
from factorynav.baselines.dagger import train as T
from factorynav.baselines.lstm_ppo.model import LocalRegionNet
from factorynav.tasks.episodes import episodes_for

def main():
    global emas
    src = Path("runs/dagger/region1_seed21_control_stretch")
    out = Path("runs/ema_pilot")
    cfg = T.config_from_dict(json.loads((src / "config.json").read_text()))
    decays = [float(d) for d in sys.argv[1:]] or [0.99, 0.995, 0.999]
    torch.set_num_threads(1)
    net = LocalRegionNet(cfg.net).eval()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)
    ck = T.resume(src / "best.pt", cfg.task, net, opt, rng, cfg.lr)
    r0 = ck["state"]["round"]
    pool = []
    for k in range(r0):
        pool += T._load_round(T.round_data(src / "data", k))
    emas = {d: copy.deepcopy(net) for d in decays}
    n_train = len(episodes_for(cfg.task, "train", str(src / "training_episodes.json")))

    def fit_ema(net, opt, pool, cfg, rng):
        net.train(); losses = []; steps = 0
        for idx in T._batches(pool, cfg, rng):
            batch = [pool[i] for i in idx]
            for pred, labels in T._windows(net, batch, cfg.window):
                loss = ((pred - labels) ** 2).sum(-1).mean()
                opt.zero_grad(); loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
                opt.step(); steps += 1; losses.append(loss.item())
                with torch.no_grad():
                    for d, e in emas.items():
                        for pe, p in zip(e.parameters(), net.parameters()):
                            pe.mul_(d).add_(p, alpha=1 - d)
        net.eval()
        return float(np.mean(losses)), steps

    ctx = mp.get_context("forkserver")
    version = 1000
    with ctx.Pool(2, initializer=T._worker_init, initargs=(dataclasses.asdict(cfg), str(src / "training_episodes.json"))) as workers, \
            open(out / "log.jsonl", "a") as log:
        for r in range(r0, 21):
            rng.integers(0, 2**31, size=cfg.episodes_per_round + cfg.check_episodes)
            rng.integers(0, n_train, size=cfg.episodes_per_round + cfg.check_episodes)
            pool += T._load_round(T.round_data(src / "data", r))
            t0 = time.perf_counter()
            loss, steps = fit_ema(net, opt, pool, cfg, rng)
            row = dict(round=r + 1, loss=loss, opt_steps=steps, fit_s=round(time.perf_counter() - t0, 1))
            for name, model in [("raw", net), *[(f"ema{d}", e) for d, e in emas.items()]]:
                w = out / f"{name}.pt"
                torch.save(model.state_dict(), w)
                version += 1
                row[name] = T._validation_check(workers, w, version, cfg, 100)
                torch.save(model.state_dict(), out / f"{name}_round{r + 1}.pt")
            print(json.dumps(row), flush=True); log.write(json.dumps(row) + "\n"); log.flush()


if __name__ == "__main__":
    main()
