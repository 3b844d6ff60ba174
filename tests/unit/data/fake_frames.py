"""A synthetic-like frame set for the GT-database tests: ``load_frame`` (raw frames), ``cache_key`` / ``locate``
(identity), a ``transform`` slot, as ``SyntheticDataset`` offers them to ``build_gt_database``."""


class FakeFrames:
    def __init__(self, frames, tag="a"):
        self.frames, self.tag, self.transform = frames, tag, None

    def __len__(self):
        return len(self.frames)

    def locate(self, i):
        return 0, i

    def cache_key(self, scene, frame):
        return f"{self.tag}-{frame}"

    def load_frame(self, i):
        return dict(self.frames[i])
