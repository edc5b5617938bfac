import platform

from biroad._code import _cpu_model, platform_info

ZEN5 = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 26
model\t\t: 2
model name\t: AMD EPYC
flags\t\t: fpu avx2 avx512f

processor\t: 1
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 17
model name\t: AMD EPYC
"""


def test_the_cpu_model_names_its_family_and_model_where_the_name_is_the_vendors_line_alone():
    # two AMD EPYC machines under one name can round a simulator's distances differently: the record tells them apart
    assert _cpu_model(ZEN5) == "AMD EPYC (family 26, model 2)"  # the first CPU's block
    assert _cpu_model(ZEN5.replace("26", "25").replace("model\t\t: 2\n", "model\t\t: 17\n")) != _cpu_model(ZEN5)
    assert _cpu_model("model name\t: Apple M2\n") == "Apple M2"  # no family or model numbers: the name alone
    assert _cpu_model("processor\t: 0\nBogoMIPS\t: 50.00\n") == (platform.processor() or None)  # an ARM board
    here = platform_info()["cpu"]
    assert here is None or (isinstance(here, str) and here.strip() == here)
