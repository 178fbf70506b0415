"""Regenerate models/lwhr/{lwhr.urdf, lwhr.xml, scene.xml} from models/robots/lwhr.toml (lwhr_qp.params.ROBOT)."""

from lwhr_qp.model_files import write_all

if __name__ == "__main__":
    for path in write_all():
        print(f"wrote {path}")
