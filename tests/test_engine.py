"""The scheduler: modules at their rates on whole ticks, fixed order at ties, pauses."""

from dataclasses import dataclass, field

from twin.engine import Scheduler


@dataclass
class Recorder:
    name: str
    log: list
    times: list = field(default_factory=list)

    def step(self, now_s):
        self.times.append(now_s)
        self.log.append(self.name)


def test_modules_run_at_their_rates_without_drift():
    scheduler = Scheduler(tick_hz=1000.0)
    log: list = []
    fast, slow = Recorder("fast", log), Recorder("slow", log)
    scheduler.add(fast, 500.0)
    scheduler.add(slow, 0.2)
    scheduler.run(1700.0)
    assert len(fast.times) == 850_000
    assert fast.times[-1] == 1699.998  # exact: integer ticks, no float drift
    assert slow.times == [5.0 * k for k in range(340)]


def test_ties_break_in_the_order_modules_were_added():
    scheduler = Scheduler(tick_hz=1000.0)
    log: list = []
    for name in ("perception", "planning", "kinematics"):
        scheduler.add(Recorder(name, log), 8.0)
    scheduler.run(1.0)
    assert log[:6] == ["perception", "planning", "kinematics"] * 2


def test_paused_modules_skip_their_turns():
    scheduler = Scheduler(tick_hz=1000.0)
    log: list = []
    module = Recorder("m", log)
    scheduler.add(module, 10.0)

    def pause():
        yield scheduler.wait(0.25, priority=0)
        scheduler.paused = True
        yield scheduler.wait(0.5, priority=0)
        scheduler.paused = False

    scheduler.add_process("pauser", pause)
    scheduler.run(1.0)
    assert module.times == [0.0, 0.1, 0.2, 0.8, 0.9]


def test_updates_apply_after_the_configured_latency():
    scheduler = Scheduler(tick_hz=1000.0)
    applied = []

    @dataclass
    class Slow:
        name: str = "slow"

        def step(self, now_s):
            return lambda: applied.append(scheduler.now_s())

    scheduler.add(Slow(), 2.0, latency_s=0.1)
    scheduler.run(1.2)
    assert applied == [0.1, 0.6, 1.1]


def test_finish_ends_the_run_early():
    scheduler = Scheduler(tick_hz=1000.0)

    @dataclass
    class Stopper:
        name: str = "stopper"

        def step(self, now_s):
            if now_s >= 0.3:
                scheduler.finish()

    scheduler.add(Stopper(), 10.0)
    assert scheduler.run(10.0) == 0.3


@dataclass
class Counter:
    """Counts its ticks; batched (``step_ticks``) unless wrapped in :class:`OneAtATime`."""

    name: str = "kinematics"
    count: int = 0
    batches: list = field(default_factory=list)

    def step(self, now_s):
        self.count += 1

    def step_ticks(self, now_s, count, period_s):
        self.batches.append((now_s, count))
        self.count += count


@dataclass
class OneAtATime:
    inner: Counter
    name: str = "kinematics"

    def step(self, now_s):
        self.inner.step(now_s)


@dataclass
class Watcher:
    """Reads the counter at its own ticks, as perception reads the movers."""

    counter: Counter
    name: str = "watcher"
    seen: list = field(default_factory=list)

    def step(self, now_s):
        self.seen.append((now_s, self.counter.count))


def _run_counter(batched: bool) -> tuple[Counter, Watcher, Scheduler]:
    scheduler = Scheduler(tick_hz=500.0)
    counter = Counter()
    watcher = Watcher(counter)
    scheduler.add(watcher, 8.0)
    scheduler.add(counter if batched else OneAtATime(counter), 500.0)
    slow = Watcher(counter, name="slow")
    scheduler.add(slow, 3.0)  # 3 Hz on a 500 Hz clock: its ticks fall between the watcher's

    def mover():  # a process with its own timeouts, as stage planning has
        while True:
            yield scheduler.wait(0.37, priority=0)
            scheduler.paused = not scheduler.paused

    scheduler.add_process("mover", mover)
    scheduler.run(10.0)
    return counter, watcher, scheduler


def test_batched_steps_give_what_one_step_a_tick_gives():
    batched, batched_watch, batched_scheduler = _run_counter(batched=True)
    single, single_watch, _ = _run_counter(batched=False)
    # every other module sees the state that one step a tick would have left
    assert batched_watch.seen == single_watch.seen
    assert batched.count == single.count
    assert batched_scheduler.timings["kinematics"].calls == single.count
    # batches really happened, and none ran past another event: each ends before the next
    # watcher tick (1/8 s), never across one
    assert max(count for _, count in batched.batches) > 1
    watcher_ticks = [round(t * 500) for t, _ in batched_watch.seen]
    for start_s, count in batched.batches:
        first, last = round(start_s * 500), round(start_s * 500) + count - 1
        assert not any(first < tick <= last for tick in watcher_ticks)
