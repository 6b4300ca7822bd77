# rosdep rules for the keys fishrig's package.xml files use that ros/rosdistro does not define (yet):
# the Foxglove SDK, Starlette and uvicorn (the console's web server) from PyPI, and Aravis's GObject
# typelib (upstream `aravis` has the library, not it).
# On a machine with rosdep (the apt route), add them once:
#   echo "yaml file://$PWD/requirements/rosdep.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-fishrig.list
#   rosdep update && rosdep install --from-paths ros_ws/src --ignore-src -y
# Every other key (python3-numpy, python3-rosbags-pip, python3-gymnasium-pip, ...) is upstream.
python3-foxglove-sdk-pip:
  debian:
    pip:
      packages: [foxglove-sdk]
  ubuntu:
    pip:
      packages: [foxglove-sdk]
python3-starlette-pip:
  debian:
    pip:
      packages: [starlette]
  ubuntu:
    pip:
      packages: [starlette]
python3-uvicorn-pip:
  debian:
    pip:
      packages: [uvicorn]
  ubuntu:
    pip:
      packages: [uvicorn]
gir1.2-aravis:
  debian: [gir1.2-aravis-0.8]
  ubuntu: [gir1.2-aravis-0.8]
