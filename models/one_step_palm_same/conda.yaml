channels:
- conda-forge
dependencies:
- python=3.11.7
- pip<=26.3.1
- pip:
  - mlflow==3.18.0
  - cloudpickle==3.1.3
  - torch==2.13.0
  - numpy==2.4.6
  - pandas==3.1.2
name: mlflow-env
