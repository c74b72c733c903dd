"""``kiip objects``: list the built-in object catalogue with sizes."""


def register(subparsers):
    p = subparsers.add_parser("objects", help="list the object catalogue with sizes")
    p.set_defaults(func=run)


def run(args) -> int:
    from kiip_drake.objects.catalogue import bounding_box_m, catalogue_names, get_object

    print(f"{'name':<26}{'size x*y*z (mm)':>22}{'parts':>7}{'mass (g)':>10}")
    for name in catalogue_names():
        obj = get_object(name)
        size = "x".join(f"{v * 1000:.1f}" for v in bounding_box_m(obj))
        print(f"{name:<26}{size:>22}{len(obj.parts):>7}{obj.mass_kg * 1000:>10.1f}")
    print("\nAlso accepted wherever an object is named: box:a,b,c | cylinder:r,h | sphere:r "
          "(metres), and YAML object files (see kiip_drake/objects/yaml_object.py).")
    return 0
