"""ResNet-18, written out in the style of torchvision's `resnet.py` (torchvision cannot be
imported beside the CPU torch wheel here).

Differences from torchvision, on purpose: `in_channels` is configurable (radar inputs have 5 or 66
channels), there is no classifier (`avgpool`/`fc`): the encoders pool the `layer4` map into
tokens themselves, and `output_stride` 16 or 8 trades the stride of layer4 (and layer3) for
dilation, as segmentation ResNets do (mmsegmentation's `dilations`; torchvision's
`replace_stride_with_dilation` covers only Bottleneck), with the same weights (decision 0069).
(Data-parallel training swaps the BatchNorms for synchronised ones after construction:
`stages.training.ddp`.)
"""
from __future__ import annotations

import torch
from torch import Tensor, nn


def conv3x3(in_planes: int, out_planes: int, stride: int = 1, dilation: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_planes, out_planes, kernel_size=3, stride=stride, padding=dilation,
                     dilation=dilation, bias=False)


def conv1x1(in_planes: int, out_planes: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_planes, out_planes, kernel_size=1, stride=stride, bias=False)


# output stride -> (layer3, layer4) dilation; a dilated layer does not downsample.
DILATIONS = {32: (1, 1), 16: (1, 2), 8: (2, 4)}


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1,
                 downsample: nn.Module | None = None, dilation: int = 1) -> None:
        super().__init__()
        self.conv1 = conv3x3(inplanes, planes, stride, dilation)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample
        self.stride = stride

    def forward(self, x: Tensor) -> Tensor:
        identity = x
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        if self.downsample is not None:
            identity = self.downsample(x)
        return self.relu(out + identity)


class ResNet(nn.Module):
    """The convolutional trunk: stem (conv1, bn1, relu, maxpool) and layer1..layer4.

    `forward` returns the `layer4` map (B, 512, ceil(H/s), ceil(W/s)) at `output_stride` s
    (32: torchvision's; 16: layer4 dilated 2 instead of strided; 8: layer3 and layer4 dilated 2
    and 4); the encoders call the parts themselves when they need to act between layers.
    """

    def __init__(self, layers: tuple[int, int, int, int] = (2, 2, 2, 2), in_channels: int = 3,
                 output_stride: int = 32) -> None:
        super().__init__()
        if output_stride not in DILATIONS:
            raise ValueError(f"output_stride must be one of {sorted(DILATIONS)}, "
                             f"got {output_stride}")
        dil3, dil4 = DILATIONS[output_stride]
        self.inplanes = 64
        self.conv1 = nn.Conv2d(in_channels, self.inplanes, kernel_size=7, stride=2, padding=3,
                               bias=False)
        self.bn1 = nn.BatchNorm2d(self.inplanes)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.layer1 = self._make_layer(64, layers[0])
        self.layer2 = self._make_layer(128, layers[1], stride=2)
        self.layer3 = self._make_layer(256, layers[2], stride=2, dilation=dil3)
        self.layer4 = self._make_layer(512, layers[3], stride=2, dilation=dil4)
        self.out_channels = 512

        for m in self.modules():  # torchvision's initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.constant_(m.weight, 1)
                nn.init.constant_(m.bias, 0)

    def _make_layer(self, planes: int, blocks: int, stride: int = 1,
                    dilation: int = 1) -> nn.Sequential:
        if dilation > 1:  # a dilated layer keeps its input's resolution
            stride = 1
        downsample = None
        if stride != 1 or self.inplanes != planes * BasicBlock.expansion:
            downsample = nn.Sequential(conv1x1(self.inplanes, planes * BasicBlock.expansion, stride),
                                       nn.BatchNorm2d(planes * BasicBlock.expansion))
        layers = [BasicBlock(self.inplanes, planes, stride, downsample, dilation)]
        self.inplanes = planes * BasicBlock.expansion
        layers += [BasicBlock(self.inplanes, planes, dilation=dilation) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def stem(self, x: Tensor) -> Tensor:
        return self.maxpool(self.relu(self.bn1(self.conv1(x))))

    def forward(self, x: Tensor) -> Tensor:
        x = self.layer2(self.layer1(self.stem(x)))
        return self.layer4(self.layer3(x))


def resnet18(in_channels: int = 3, output_stride: int = 32) -> ResNet:
    return ResNet((2, 2, 2, 2), in_channels=in_channels, output_stride=output_stride)


def count_parameters(module: torch.nn.Module, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)
