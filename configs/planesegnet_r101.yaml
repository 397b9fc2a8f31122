# The paper's PlaneSegNet: ResNet-101, 256-channel FPN P3-P7 with RFA, k = 32 prototypes,
# YOLACT++ anchors (3 scales x 3 aspect ratios per location), FF-NMS, 550x550 input.
base: base.yaml
model:
  name: planesegnet_r101
  backbone:
    name: resnet101
    dcn_stages: [3, 4, 5]   # YOLACT++ deformable convs in C3-C5 ...
    dcn_interval: 3         # ... in every 3rd block
  fpn: {channels: 256, rfa: true, rfa_ratios: [0.1, 0.2, 0.3]}
  protonet: {num_convs: 3, channels: 256, num_prototypes: 32, upsample: true}
  head:
    channels: 256
    anchor_sizes: [24, 48, 96, 192, 384]
    scales_per_octave: 3
    aspect_ratios: [1.0, 0.5, 2.0]
  input: {width: 550, height: 550}
