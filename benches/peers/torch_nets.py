"""The four nets in PyTorch, written from shared/spec/models.md, with
attribute names that make their state_dict keys the names drive's
`export --safetensors` writes (docs/deploy.md, "Weights for PyTorch"; every key:
docs/pytorch-layout.md). Load with `load(name, "net.safetensors")`.
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

ACT = {"relu": F.relu, "elu": F.elu, "sigmoid": torch.sigmoid}


class ConvAct(nn.Module):
    """conv(k, s, p) in->out, act[, BN] (BatchNorm after the activation)."""

    def __init__(self, cin, cout, k=3, s=1, p=1, act="relu", bn=True):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, k, s, p)
        self.act = act
        self.bn = nn.BatchNorm2d(cout) if bn else None

    def forward(self, x):
        x = ACT[self.act](self.conv(x))
        return self.bn(x) if self.bn is not None else x


class LinearAct(nn.Module):
    def __init__(self, din, dout, act="relu", bn=True):
        super().__init__()
        self.linear = nn.Linear(din, dout)
        self.act = act
        self.bn = nn.BatchNorm1d(dout) if bn else None

    def forward(self, x):
        x = ACT[self.act](self.linear(x))
        return self.bn(x) if self.bn is not None else x


def pool(kind):
    return nn.MaxPool2d(3, 2, ceil_mode=True) if kind == "max" else nn.AvgPool2d(3, 2, ceil_mode=True)


class Fcn(nn.Module):
    def __init__(self, act="relu"):
        super().__init__()
        p = "avg" if act == "elu" else "max"
        self.c1 = ConvAct(36, 16, 3, 2, 0, act)
        self.drop1 = nn.Dropout(0.1)
        self.c2 = ConvAct(16, 16, act=act)
        self.c3 = ConvAct(16, 24, act=act)
        self.pool3 = pool(p)
        self.c4 = ConvAct(24, 24, act=act)
        self.c5 = ConvAct(24, 32, act=act)
        self.pool5 = pool(p)
        self.drop5 = nn.Dropout2d(0.5)
        self.c6 = ConvAct(32, 32, act=act)
        self.c7 = ConvAct(32, 48, act=act)
        self.pool7 = pool(p)
        self.c8 = ConvAct(48, 48, act=act)
        self.drop8 = nn.Dropout2d(0.5)
        self.c9 = ConvAct(48, 32, 3, 2, 1, act)
        self.c10 = ConvAct(32, 24, 3, 2, 1, act)
        self.c11 = ConvAct(24, 12, 3, 2, 1, "sigmoid", bn=False)

    def forward(self, x):
        x = self.drop1(self.c1(x))
        x = self.pool3(self.c3(self.c2(x)))
        x = self.drop5(self.pool5(self.c5(self.c4(x))))
        x = self.pool7(self.c7(self.c6(x)))
        x = self.drop8(self.c8(x))
        x = self.c11(self.c10(self.c9(x)))
        return x.reshape(x.shape[0], 12, 2)


class Fire(nn.Module):
    def __init__(self, cin, s, e1, e3):
        super().__init__()
        self.squeeze = nn.Conv2d(cin, s, 1)
        self.expand1 = nn.Conv2d(s, e1, 1)
        self.expand3 = nn.Conv2d(s, e3, 3, padding=1)
        self.bn = nn.BatchNorm2d(e1 + e3)

    def forward(self, x):
        s = F.elu(self.squeeze(x))
        return self.bn(torch.cat([F.elu(self.expand1(s)), F.elu(self.expand3(s))], 1))


class SqueezeHead(nn.Module):
    def __init__(self, cin):
        super().__init__()
        self.h1 = ConvAct(cin, 12, act="elu")
        self.h2 = ConvAct(12, 16, act="elu")
        self.h3 = ConvAct(16, 16, 3, 2, 0, "elu")
        self.pool = pool("avg")

    def forward(self, x):
        return self.pool(self.h3(self.h2(self.h1(x))))


class FireBody(nn.Module):
    def __init__(self):
        super().__init__()
        self.f1, self.f2, self.f3 = Fire(16, 4, 8, 8), Fire(16, 12, 12, 12), Fire(24, 16, 16, 16)
        self.pool1 = pool("avg")
        self.f4, self.f5 = Fire(32, 16, 16, 16), Fire(32, 24, 24, 24)
        self.drop = nn.Dropout2d(0.5)
        self.f6, self.f7 = Fire(48, 24, 24, 24), Fire(48, 32, 32, 32)
        self.pool2 = pool("avg")
        self.f8 = Fire(64, 32, 32, 32)

    def forward(self, x):
        x = self.pool1(self.f3(self.f2(self.f1(x))))
        x = self.drop(self.f5(self.f4(x)))
        x = self.pool2(self.f7(self.f6(x)))
        return self.f8(x)


class SqueezeFcn(nn.Module):
    def __init__(self):
        super().__init__()
        self.head = SqueezeHead(36)
        self.body = FireBody()
        self.t1 = ConvAct(64, 48, 3, 2, 1, "elu")
        self.t2 = ConvAct(48, 32, 3, 2, 1, "elu")
        self.t3 = ConvAct(32, 12, 3, 2, 1, "sigmoid", bn=False)

    def forward(self, x):
        x = self.t3(self.t2(self.t1(self.body(self.head(x)))))
        return x.reshape(x.shape[0], 12, 2)


class FrameCnn(nn.Module):
    def __init__(self):
        super().__init__()
        self.head = SqueezeHead(6)
        self.body = FireBody()
        self.t1 = ConvAct(64, 32, 3, 2, 1, "elu")
        self.t2 = ConvAct(32, 16, 3, 2, 1, "elu")
        self.t3 = ConvAct(16, 16, 3, 2, 1, "elu")

    def forward(self, x):
        x = self.t3(self.t2(self.t1(self.body(self.head(x)))))
        return x.reshape(x.shape[0], 32)


class StepHead(nn.Module):
    def __init__(self):
        super().__init__()
        self.bn1 = nn.BatchNorm1d(64)
        self.drop = nn.Dropout(0.25)
        self.fc1 = nn.Linear(64, 24)
        self.bn2 = nn.BatchNorm1d(24)
        self.fc2 = nn.Linear(24, 2)

    def forward(self, x):
        x = self.bn2(F.elu(self.fc1(self.drop(self.bn1(x)))))
        return torch.sigmoid(self.fc2(x))


class Frfcn(nn.Module):
    def __init__(self):
        super().__init__()
        self.cnn = FrameCnn()
        self.encoder = nn.LSTM(32, 64, batch_first=True)
        self.decoder = nn.LSTM(1, 64, batch_first=True)
        self.head = StepHead()

    def forward(self, x):
        b = x.shape[0]
        emb = self.cnn(x.reshape(b * 6, 6, 94, 168)).reshape(b, 6, 32)
        return self.predict(emb)

    def predict(self, emb):
        b = emb.shape[0]
        _, state = self.encoder(emb)
        out, _ = self.decoder(emb.new_zeros(b, 12, 1), state)
        return self.head(out.reshape(b * 12, 64)).reshape(b, 12, 2)


class Nvidia(nn.Module):
    def __init__(self):
        super().__init__()
        self.c1 = ConvAct(36, 24, 5, 2, 0)
        self.c2 = ConvAct(24, 36, 5, 2, 0, bn=False)
        self.c3 = ConvAct(36, 48, 5, 2, 0)
        self.drop3 = nn.Dropout2d(0.5)
        self.c4 = ConvAct(48, 64, 3, 2, 0)
        self.c5 = ConvAct(64, 64, 3, 1, 0)
        self.drop_fc1 = nn.Dropout(0.5)
        self.fc1 = LinearAct(768, 250)
        self.drop_fc2 = nn.Dropout(0.5)
        self.fc2 = LinearAct(250, 100)
        self.drop_fc3 = nn.Dropout(0.5)
        self.fc3 = LinearAct(100, 24, "sigmoid", bn=False)

    def forward(self, x):
        x = self.drop3(self.c3(self.c2(self.c1(x))))
        x = self.c5(self.c4(x)).flatten(1)
        x = self.fc1(self.drop_fc1(x))
        x = self.fc2(self.drop_fc2(x))
        x = self.fc3(self.drop_fc3(x))
        return x.reshape(x.shape[0], 12, 2)


NETS = {"fcn": Fcn, "squeezefcn": SqueezeFcn, "frfcn": Frfcn, "nvidia": Nvidia}


def load(name, safetensors_path=None):
    """The net `name`; with a path, its weights from drive's safetensors export (strictly)."""
    net = NETS[name]()
    if safetensors_path:
        from safetensors.torch import load_file

        net.load_state_dict(load_file(safetensors_path), strict=True)
    return net
