# A sequence on disk in mvmocap's format (calibration.toml + images/<camera>/NNNNNN.png);
# write one with: mvmocap generate dataset=synthetic_handshake out=DIR
name: folder
path: ???            # dataset folder, e.g. dataset.path=/data/take1
num_persons: null    # default: dataset.toml, then gt/joints.npz, else 2
bounds: null         # [[xmin,ymin,zmin],[xmax,ymax,zmax]] metres; default: dataset.toml
fps: null            # default: dataset.toml, else 30
