# The paper's baseline: YOLACT++ (ResNet-101), no RFA, Fast NMS.
base: planesegnet_r101.yaml
model:
  name: yolact_r101
  fpn: {rfa: false}
  post: {nms: fast}
