# PlaneSegNet with a ResNet-50 backbone.
base: planesegnet_r101.yaml
model:
  name: planesegnet_r50
  backbone: {name: resnet50}
